"""Many lockstep flights: fault campaigns (holofc campaign) and sweeps (holofc sweep)."""
