"""The flight core: everything the vehicle computes between input bytes and command bytes.

One object (holofc.core.pipeline.FlightCore), one step per tick, on every clock: the
daemon (holofc.daemon.loop), lockstep, the offline simulator and `holofc replay`. Its
state as data is holofc.core.corestate; its inputs in the flight log, holofc.core.corelog.
Import the modules themselves (this package imports nothing, so importing
holofc.core.corestate does not load the flight stack).
"""
