"""The lockstep scheduler: the world's 2 ms steps and the core's ticks on one virtual clock.

Lockstep builds a flight's parts from its LockstepConfig (the world, the core, the
core's timer: VirtualClock, the paths between them: Links, the ground's requests:
GroundRequests, the truth monitor) and runs them in the order the package's docstring
gives; each part is tested on its own (tests/test_lockstep_parts.py).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import cast

import numpy as np

from holofc.core import corelog
from holofc.core.inout import CoreInput
from holofc.core.pipeline import FlightCore
from holofc.daemon import logrow
from holofc.params import Params, params_to_toml
from holofc.sim.lockstep.clock import VirtualClock
from holofc.sim.lockstep.config import (
    LockstepConfig,
    LockstepResult,
    default_duration_s,
    lockstep_daemon_config,
    mission_overhead_s,
)
from holofc.sim.lockstep.judge import TruthMonitor, judge, rows_sha256
from holofc.sim.lockstep.script import GroundRequests, GroundScript
from holofc.sim.lockstep.transport import Links
from holofc.sim.world.emu_boards import ImuBoard
from holofc.sim.world.fw_world import FirmwareWorld, make_world
from holofc.sim.world.world import STEP_NS

__all__ = ["Lockstep", "run_lockstep"]


class Lockstep:
    """One lockstep flight: build with the flight's configuration, then run() (or step(j)
    world step by world step). See run_lockstep for script, core_hook, after_tick and
    until_s."""

    def __init__(self, cfg: LockstepConfig, params: Params | None = None, *,
                 script=None, core_hook=None, after_tick=None,
                 until_s: float | None = None):
        self.cfg = cfg
        self.params = params = params or Params()
        self.dcfg = dcfg = lockstep_daemon_config(cfg)
        duration = (cfg.duration_s if cfg.duration_s is not None
                    else default_duration_s(cfg.scenario, cfg.trajectory))
        rng = np.random.default_rng([cfg.seed, 2])   # transport and phase: their own stream
        tr = cfg.transport
        # the emulated board's command timeout is the one the daemon is told the board has
        self.world = world = make_world(
            cfg.boards, params, seed=cfg.seed, faults=cfg.faults,
            sensor_noise=cfg.sensor_noise, realism=cfg.realism,
            uc_cmd_timeout_ms=round(dcfg.failsafe.uc_board_timeout_s * 1000),
            imu_path=cfg.imu_path)
        # a timed world (the firmware) dates each chunk of bytes; EmulatedWorld's come out
        # at the step's instant
        self.timed = hasattr(world, "sense_timed")
        self.core = core = FlightCore(dcfg, params, t0_ns=0)
        if script is not None and hasattr(script, "attach"):
            script.attach(world, core)
        period = core.period_ns
        phase = (cfg.core_phase_ns if cfg.core_phase_ns is not None
                 else int(rng.integers(0, period)))
        # the python boards' own IMU path (ImuBoard.PATH_NS, the wire in it unless the
        # transport's uart adds the bytes' time itself); the firmware times its own
        board_ns = 0 if self.timed else world.imu_path_ns
        if board_ns and tr.uart:
            board_ns -= ImuBoard.WIRE_NS
        rm = world.realism.mocap  # the mocap system's own latency and jitter (realism)
        cf = cfg.core_faults
        self.links = Links(tr, cf, rng, board_ns, int(round(rm.latency_s * 1e9)),
                           int(round(rm.jitter_s * 1e9)))
        self.clock = VirtualClock(period, phase,
                                  [(int(t * 1e9), int((t + d) * 1e9)) for t, d in cf.stalls])
        if script is None:
            script = GroundScript(cfg.scenario, cfg.duration_s, cfg.attitude, cfg.start_s,
                                  cfg.trajectory)
        self.script = script
        self.requests = GroundRequests(script, cf.requests)
        self.inp = inp = CoreInput()
        inp.links.append((0, "imu", True, "opened"))
        inp.links.append((0, "uc", True, "opened"))
        self.recorder = None
        if cfg.log_path is not None:
            self.recorder = corelog.FlightRecorder(
                columns=logrow.COLUMNS, rate_hz=dcfg.daemon.rate_hz,
                flush_period_s=dcfg.log.flush_period_s, clock="virtual", auto_flush=True)
        self.monitor = TruthMonitor(world, core)
        self.core_hook, self.after_tick, self.until_s = core_hook, after_tick, until_s
        max_s = until_s if until_s is not None else cfg.max_s if cfg.max_s is not None else (
            cfg.start_s + 10.0 + duration + mission_overhead_s(dcfg) + 40.0)
        self.n_steps = int(max_s * 1e9 // STEP_NS)
        self.events: list = []
        self.stop = False             # after_tick asked to end
        self._done_at: int | None = None

    # -- the core's side
    def tick(self, t_tick: int, k_tick: int, missed: int, late: bool) -> None:
        """One core tick at t_tick: what arrived, the ground's requests, the core's step,
        its uC bytes on their way, the flight log's row, the replies."""
        core, inp, links, clock = self.core, self.inp, self.links, self.clock
        links.deliver(t_tick, late, inp)
        t_s = t_tick * 1e-9
        self.requests.poll(t_tick, t_s, core, inp.requests)
        if self.core_hook is not None:
            self.core_hook(core, t_s)
        out = core.step(t_tick, k_tick, missed, inp)
        written = links.send_uc(t_tick, out.uc_tx) if out.uc_tx else 0
        rec = self.recorder
        if rec is not None:
            cfg = self.cfg
            if out.log_open is not None:
                assert cfg.log_path is not None   # the recorder is made only with a path
                rec.open(cfg.log_path, dict(out.log_open, seed=str(cfg.seed),
                                            lockstep=json.dumps(cfg.as_dict())),
                         core.snapshot(), t_tick)
            elif rec.log is not None:
                pe = clock.period_error_ns(t_tick)
                rec.tick(t_tick, k_tick, missed, inp, out, (pe * 1e-3, 0.0),
                         lambda: params_to_toml(core.params))
        inp.clear()
        inp.uc_written = written
        if out.events:
            self.events.extend(out.events)
        if out.replies:
            self.requests.on_replies(out.replies, core.sup.state.name)
        if out.log_close and rec is not None:
            rec.close()
        clock.ticked(t_tick, k_tick, out.timer_shift_ns)
        self.monitor.after_tick(t_s)
        if self.after_tick is not None and self.after_tick(core, self.world, t_s, out):
            self.stop = True

    def run_ticks(self, t_w: int) -> None:
        """The core's ticks due by t_w."""
        due = self.clock.due
        while (d := due(t_w)) is not None:
            self.tick(*d)

    # -- the world's side
    def step(self, j: int) -> bool:
        """World step j (t_j = j * 2 ms) and the core's ticks in it; True: the flight is
        over (the script done 0.2 s ago, or after_tick said stop)."""
        world, links = self.world, self.links
        t_w = j * STEP_NS
        # 1. the world's outputs at t_j
        if self.timed:   # (the world is a FirmwareWorld: __init__'s self.timed)
            imu_chunks, pose = cast(FirmwareWorld, world).sense_timed(j)
            links.to_host(links.imu, "imu", imu_chunks)
            links.pose(t_w, pose)
        else:
            imu_b, pose = world.sense(j)
            links.sense(t_w, imu_b, pose)
        # 2. the core's ticks due by t_j
        self.run_ticks(t_w)
        # 3. the uC board and the physics
        if self.timed:
            # the boards stop at each of the core's ticks inside the step: the tick reads
            # what they sent by then, its bytes reach the board when they arrive
            t_end = t_w + STEP_NS
            fw = cast(FirmwareWorld, world)
            while (t_next := self.clock.next_tick_ns()) < t_end:
                imu_chunks, uc_chunks = fw.run_boards(t_next, links.from_host())
                links.to_host(links.imu, "imu", imu_chunks)
                links.to_host(links.uc_up, "uc", uc_chunks)
                self.run_ticks(t_next)
            links.to_host(links.uc_up, "uc", fw.actuate_timed(j, links.from_host()))
        else:
            links.from_board(t_w, world.actuate(j, links.to_board(t_w)))
        self.monitor.after_step(t_w)
        if self.script.state == "done" and self._done_at is None:
            self._done_at = j
        if self._done_at is not None and j - self._done_at >= 100:  # 0.2 s for the last frames
            return True
        return self.stop

    def run(self) -> LockstepResult:
        """Fly to the end and judge the flight."""
        j = 0
        for j in range(self.n_steps):
            if self.step(j):
                break
        if self.recorder is not None:
            self.recorder.close()
        return self.result((j + 1) * STEP_NS * 1e-9)

    def result(self, sim_s: float) -> LockstepResult:
        cfg, core, world = self.cfg, self.core, self.world
        res = judge(cfg, core, world, self.script, self.monitor, sim_s, self.events,
                    self.until_s)
        res.counters["extra_replies"] = [dict(obj, state=st) if isinstance(obj, dict) else obj
                                         for _, obj, st in self.requests.extra_replies]
        res.counters["mocap_faults_injected"] = self.links.mocap_faults.injected
        res.core, res.world = core, world
        if cfg.log_path is not None and Path(cfg.log_path).exists():
            res.log_path = cfg.log_path
            res.log_sha256 = hashlib.sha256(Path(cfg.log_path).read_bytes()).hexdigest()
            res.rows_sha256 = rows_sha256(cfg.log_path)
        return res


def run_lockstep(cfg: LockstepConfig, params: Params | None = None, *,
                 script=None, core_hook=None,
                 after_tick=None, until_s: float | None = None) -> LockstepResult:
    """Fly cfg's scenario from the ground, start to disarm (GroundScript), or what
    `script` does (poll(t_s, core) -> Request | None, on_reply(rid, obj), state "done"
    to end; the offline simulator's LaunchScript flies the paper's trajectory).

    core_hook(core, t_s) is called before each core tick (tests use it to break things
    inside the core), after_tick(core, world, t_s, out) -> stop? after it; neither may
    read clocks or draw random numbers. until_s: end there (virtual time)."""
    return Lockstep(cfg, params, script=script, core_hook=core_hook, after_tick=after_tick,
                    until_s=until_s).run()
