"""The emulated world and boards (python and firmware in simavr), holofc emulate."""
