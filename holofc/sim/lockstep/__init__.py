"""Lockstep: the flight core and the emulated boards on one virtual clock, deterministically.

What `holofc demo` flies in real time over pseudo-terminals and Zenoh, flown here in one
process on a virtual clock (as PX4's and ArduPilot's SITL lockstep do): the same
EmulatedWorld (plant, sensors, the boards' logic, faults) and the same FlightCore, the
byte streams through the real codecs, a ground script that arms, flies and disarms
through the core's request interface. Nothing reads a clock; the randomness (sensor
noise, transport jitter, faults) comes from the seed, so the same seed and parameters
give the same flight and the same flight log, byte for byte, at any CPU speed.

The timeline, in ns of virtual time (world step j at t_j = j * 2 ms):

  world.sense(j)      IMU bytes and the mocap pose leave at t_j; each path adds its
                      latency (Transport: base + seeded jitter, FIFO per path)
  core tick k         at its timer's deadline (phase set by the seed, moved by the phase
                      lock); takes what arrived by then; its uC bytes leave compute_ns
                      later and arrive after the uC path's latency
  world.actuate(j)    the uC board takes the bytes that arrived by t_j, the plant moves on

with ties in that order: with every latency 0 and the core's phase 0 (Transport.PAPER),
the core reads the sensors and its commands act within the same step, the paper's loop.
A stall of the loop (CoreFaults.stalls) is the daemon not running: its deadlines pass,
what arrives meanwhile waits in the kernel's buffers and is read, stamped with the
wake-up time, by the tick that ends the stall (missed > 0), as on the real machine.

run_lockstep(LockstepConfig, params) -> LockstepResult; holofc.sim.campaign.campaign flies many,
holofc.ground.demo_lockstep flies and reports the demo's. The parts, each testable alone:

  config     LockstepConfig, Transport, CoreFaults, LockstepResult: what a flight is
  clock      VirtualClock: the core timer's deadlines, the phase lock's shifts, stalls
  transport  Links (LinkPath per direction, MocapFaults): between the world and the core
  script     GroundScript, GroundRequests: the ground's requests and their replies
  judge      TruthMonitor, judge: the truth against the plant, the outcome
  scheduler  Lockstep: the world's steps and the core's ticks in order; run_lockstep
"""

from holofc.sim.lockstep.clock import VirtualClock
from holofc.sim.lockstep.config import (
    OUTCOMES,
    CoreFaults,
    LockstepConfig,
    LockstepResult,
    Transport,
    default_duration_s,
    lockstep_daemon_config,
)
from holofc.sim.lockstep.judge import TruthMonitor, result_digest, rows_sha256, truth_errors_py
from holofc.sim.lockstep.scheduler import Lockstep, run_lockstep
from holofc.sim.lockstep.script import GroundRequests, GroundScript
from holofc.sim.lockstep.transport import LinkPath, Links, MocapFaults

__all__ = ["Transport", "CoreFaults", "LockstepConfig", "LockstepResult", "run_lockstep",
           "Lockstep", "GroundScript", "GroundRequests", "OUTCOMES", "lockstep_daemon_config",
           "default_duration_s", "VirtualClock", "Links", "LinkPath", "MocapFaults",
           "TruthMonitor", "truth_errors_py", "result_digest", "rows_sha256"]
