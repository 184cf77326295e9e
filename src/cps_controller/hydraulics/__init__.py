"""Pure hydraulics shared by the control core and the plant: the orifice law and the valves'
static characteristic (ideal or measured map), plus the map file reader.

Nothing here reads the configuration or imports pydantic: the core and the plant build on it.
"""
