"""The simulated world: truth fields, and a MAVLink stub vehicle fleet that real
ground software accepts. Planners never import the truth fields; they only see readings."""
