"""The simulator, by what each folder holds (none imports holofc.ground: tests/test_layers.py;
closed_loop's realistic mode and fw_flight fly in lockstep, through function-local imports):

  plant/     the complete model and actuators (plant), the boards' readings (sensors_sim),
             realism profiles, the offline closed loop (closed_loop) and its figures
  world/     the emulated world and boards: EmulatedWorld (world), the boards' C logic
             (emu_boards), faults, ptys, holofc emulate (emulate); the firmware in simavr
             (fw_boards, fw_world, fw_flight, fw_build, fw_host)
  lockstep/  the flight core and a world on one virtual clock (run_lockstep)
  campaign/  many lockstep flights: fault campaigns (campaign, trajcampaign), sweeps
"""
