"""The planner's MAVLink side: connection, telemetry, commands, the mission protocol,
geodesy between the field domain and WGS84, and mission files."""
