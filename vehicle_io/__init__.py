"""The planner's MAVLink side: connection, telemetry, commands, the mission protocol,
geodesy between the field domain and WGS84, and mission files.

Modules (one job each):
  client       `Vehicle`: the facade a planner uses (start here)
  link         connection URLs, our GCS ids and heartbeat, waiting for the vehicle
  autopilot    ArduPilot / PX4 conventions (modes, home item, take-off, mission start)
  telemetry    the vehicle's state and events, with receive timestamps
  transaction  the request/response state-machine base driven by `Vehicle.run`
  commands     COMMAND_LONG / COMMAND_INT with COMMAND_ACK, PARAM_SET, PARAM_REQUEST_READ
  mission      mission upload, download, clear, set current (protocol client)
  items        `MissionItem` and the waypoint-mission builder
  fence        `Fence` (inclusion/exclusion polygons, exclusion circles) and its items
  missionfiles QGroundControl .plan and QGC WPL 110 .waypoints
  geodesy      `GeoFrame`: domain (x, y) <-> WGS84
  errors       the `VehicleIOError` subclasses raised here
  mav          pymavlink imported with MAVLink 2
"""
