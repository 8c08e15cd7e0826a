"""The firmware's figures in simavr (firmware/README.md, "Measured in simavr"): one command.

Runs both AVR ELFs in the co-simulation (holofc.sim.world.fw_boards) through scripted host
traffic and faults, and prints each figure with what produced it: motor stop after
the last valid command (silence, a stream of bad-CRC frames, a BL-Ctrl holding SDA
low), BL-Ctrl writes per second, CPU cycles per SPIN_CMD and per IMU frame, the CRC
per byte, the interrupts, the decoder's share of the uC board's CPU under hostile
bytes at line rate,
the main loops' longest iteration against the 30 ms watchdog, and how fast the
co-simulation runs against real time. Deterministic: the same ELFs give the same
figures (wall times aside).

Usage: python tools/fw_measure.py [--uc-elf ELF] [--json]
  --uc-elf: another uC board ELF for the hostile-bytes figure (e.g. an older build,
  with --host-baud its rate); the other figures use firmware/build/avr/*.elf.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from holofc.protocol import SpinCmd, TiltCmd  # noqa: E402
from holofc.sim.world.fw_boards import IMU, UC, FirmwareBoards, build_firmware  # noqa: E402
from holofc.sim.world.fw_host import MS, HostRig  # noqa: E402

CYCLES_PER_MS = 20_000


def _rig(**kw) -> HostRig:
    return HostRig(FirmwareBoards(build=False, **kw))


def motor_stop() -> dict:
    """ms from the last valid SPIN_CMD (its last byte in) to all four BL-Ctrls at 0."""
    out = {}
    rig = _armed_rig()
    rig.run(150)
    out["silence"] = rig.stop_delay_ms(rig.spin_in_ns[-1])
    rig = _armed_rig()
    t_last = rig.spin_in_ns[-1]
    for k in range(60):
        frame = bytearray(rig.enc.encode(SpinCmd((200, 200, 200, 200))))
        frame[6 + k % 4] ^= 0x10
        rig.send_raw(bytes(frame))
        rig.run(4)
    out["bad_crc_stream"] = rig.stop_delay_ms(t_last)
    rig = _armed_rig()
    t_last = rig.spin_in_ns[-1]
    rig.fw.set_blctrl_fault(2, hold_sda_clocks=5)
    rig.run(150)
    out["blctrl_holds_sda_5_clocks"] = rig.stop_delay_ms(t_last)
    rig = _armed_rig()
    rig.fw.set_blctrl_fault(2, hold_sda_clocks=0)
    rig.run(150)
    out["blctrl_holds_sda_for_ever"] = ("never: no transfer gets through a bus held low; "
                                        "the BL-Ctrls keep their last setpoint")
    return out


def _armed_rig() -> HostRig:
    """Armed, 100 ms of SPIN_CMD at 250 Hz behind it."""
    rig = _rig()
    rig.run(10)
    rig.arm()
    rig.run(100, spin=(100, 100, 100, 100))
    return rig


def writes_per_second() -> dict:
    out = {}
    rig = _rig()
    rig.run(1300)
    w = [m for t, m, _ in rig.setpoints if 200 * MS <= t < 1200 * MS]
    out["disarmed_refresh"] = [w.count(i) for i in range(4)]
    rig = _rig()
    rig.run(10)
    rig.arm()
    jitter_us = [0, 600, -600, 300, -300, 450, -150, 0, 500, -450]
    t0 = rig.t_ns
    for k in range(400):
        rig.step(t0 + k * 4 * MS + jitter_us[k % 10] * 1000 + MS - rig.t_ns)
        rig.send(SpinCmd((60, 61, 62, 63)))
        if k % 9 in (4, 8):
            rig.send(TiltCmd((500, 510, 520, 530)))
    w = [m for t, m, _ in rig.setpoints if t0 + 300 * MS <= t < t0 + 1300 * MS]
    out["spin_cmd_250_hz_jitter_0.6_ms"] = [w.count(i) for i in range(4)]
    return out


def cycles() -> dict:
    """CPU cycles per call of the firmware's functions (interrupts that hit them included)
    over 1 s: the host sends SPIN_CMD at 250 Hz and nothing else."""
    rig = _rig()
    fw = rig.fw
    names = {UC: ["proto_decoder_feed", "uc_step", "hal_i2c_write"],
             IMU: ["imu_tick", "hal_i2c_read", "hal_uart_write", "proto_crc16"]}
    slots = {(b, n): fw.profile(b, n) for b, ns in names.items() for n in ns}
    rig.run(10)
    rig.arm()
    base = {(b, n): fw.profile_get(b, s) for (b, n), s in slots.items()}
    n_imu0 = len(rig.imu_frames)
    rig.run(1000, spin=(100, 50, 60, 70))
    got = {f"{('uc', 'imu')[b]}.{n}": [x - y for x, y in zip(fw.profile_get(b, s),
                                                              base[(b, n)], strict=True)]
           for (b, n), s in slots.items()}
    for (b, n), s_ in slots.items():
        k = f"{('uc', 'imu')[b]}.{n}"
        calls, cyc, _ = got[k]
        got[k] = {"calls": calls, "cycles": cyc, "mean": round(cyc / calls) if calls else None,
                  "max": fw.profile_get(b, s_)[2]}
    frames = [f for _, f in rig.imu_frames[n_imu0:]]
    crc_bytes = sum(17 if f.type == 0x01 else 16 for f in frames)  # VERSION..PAYLOAD
    n_spin = 250
    dec = got["uc.proto_decoder_feed"]["cycles"]
    crc = got["imu.proto_crc16"]
    return {
        "spin_cmd_decode_cycles": round(dec / n_spin),
        "spin_cmd_blctrl_writes_cycles": 4 * got["uc.hal_i2c_write"]["mean"],
        "uc_step_max_cycles": got["uc.uc_step"]["max"],
        "imu_frame_build_cycles": got["imu.imu_tick"]["mean"],
        "imu_frame_build_max_cycles": got["imu.imu_tick"]["max"],
        "imu_blctrl_reads_cycles": 4 * got["imu.hal_i2c_read"]["mean"],
        "imu_uart_write_cycles": got["imu.hal_uart_write"]["mean"],
        "crc16_cycles_per_byte": round(crc["calls"] * crc["mean"] / crc_bytes, 1),
        "raw": got,
    }


ISRS = {UC: {"__vector_16": "TIMER0_COMPA (tick)", "__vector_20": "USART0_RX",
             "__vector_21": "USART0_UDRE"},
        IMU: {"__vector_16": "TIMER0_COMPA (tick)", "__vector_21": "USART0_UDRE",
              "__vector_24": "ADC"}}


def isrs() -> dict:
    """Cycles per interrupt (entry to RETI) and their share of the CPU, over 1 s of SPIN_CMD
    at 250 Hz and TILT_CMD at 55 Hz (uC) and the 250 Hz IMU stream (IMU)."""
    rig = _rig()
    slots = {(b, v): rig.fw.profile(b, v) for b, vs in ISRS.items() for v in vs}
    rig.run(10)
    rig.arm()
    base = {k: rig.fw.profile_get(k[0], s_) for k, s_ in slots.items()}
    for k in range(250):
        rig.send(SpinCmd((100, 50, 60, 70)))
        if k % 9 in (4, 8):
            rig.send(TiltCmd((500, 510, 520, 530)))
        rig.run(4)
    out = {}
    for (b, v), s_ in slots.items():
        calls, cyc, mx = rig.fw.profile_get(b, s_)
        calls -= base[(b, v)][0]
        cyc -= base[(b, v)][1]
        out[f"{('uc', 'imu')[b]} {ISRS[b][v]}"] = {
            "per_s": calls, "mean_cycles": round(cyc / calls, 1) if calls else None,
            "max_cycles": mx, "cpu_share": round(cyc / 20_000_000, 4)}
    return out


def _hostile_share(uc_elf: Path | None, host_baud: int | None, unit: bytes) -> dict:
    kw = {}
    if uc_elf is not None:
        kw["uc_elf"] = uc_elf
    if host_baud is not None:
        kw["host_baud"] = host_baud
    fw = FirmwareBoards(build=False, **kw)
    slot = fw.profile(UC, "proto_decoder_feed")
    baud = host_baud or 250000
    per_tick = baud // 10 // 500  # bytes the line carries in 2 ms
    stream = unit * (per_tick // len(unit) + 1)
    fw.advance(20 * MS)
    c0 = fw.profile_get(UC, slot)[1]
    for _ in range(250):
        fw.advance(fw.now_ns + 2 * MS, stream[:per_tick])
    calls, cyc, _ = fw.profile_get(UC, slot)
    share = (cyc - c0) / (0.5 * 20_000_000)
    fw.close()
    return {"decoder_cpu_share": round(share, 4), "bytes_per_s": per_tick * 500,
            "pattern": unit.hex(" ")}


def hostile_bytes(uc_elf: Path | None, host_baud: int | None, version: int) -> dict:
    """The decoder's share of the uC board's CPU when the line carries, at its full rate,
    bytes made to cost the most: a false header every 6 bytes. Since issue 24 an unknown
    TYPE is refused at its header, so the costliest is a known TYPE's header with the
    longest LEN (IMU_DATA, 13: every candidate waits for 21 bytes, then runs its CRC); the
    unknown-TYPE pattern (LEN 32, which waited for 40 bytes before) is measured too."""
    known = _hostile_share(uc_elf, host_baud, bytes((0xA5, 0x5A, version, 0x01, 0x00, 0x0D)))
    unknown = _hostile_share(uc_elf, host_baud, bytes((0xA5, 0x5A, version, 0x7E, 0x00, 0x20)))
    return {**known, "unknown_type_pattern": unknown,
            "elf": str(uc_elf or "firmware/build/avr/uc_board.elf")}


def loop_max() -> dict:
    """Longest main-loop iteration (between watchdog kicks), ms, against WDTO_30MS."""
    out = {}
    cases = {
        "hover_traffic": lambda fw: None,
        "blctrl_holds_sda_for_ever": lambda fw: fw.set_blctrl_fault(1, hold_sda_clocks=0),
        "blctrls_stretch_100_us": lambda fw: [fw.set_blctrl_fault(i, stretch_ns=100_000)
                                              for i in range(4)],
        "blctrls_stretch_1_ms": lambda fw: [fw.set_blctrl_fault(i, stretch_ns=1_000_000)
                                            for i in range(4)],
    }
    for name, fault in cases.items():
        rig = _rig()
        rig.run(10)
        rig.arm()
        fault(rig.fw)
        for k in range(125):
            rig.send(SpinCmd((k % 200, 50, 60, 70)))
            if k % 9 in (4, 8):
                rig.send(TiltCmd((500, 510, 520, 530)))
            rig.run(4)
        out[name] = {"uc_ms": rig.fw.stats(UC)["loop_max_cycles"] / CYCLES_PER_MS,
                     "imu_ms": rig.fw.stats(IMU)["loop_max_cycles"] / CYCLES_PER_MS,
                     "resets": rig.fw.stats(UC)["resets"] + rig.fw.stats(IMU)["resets"],
                     "stack_max_bytes": (rig.fw.stats(UC)["stack_max_bytes"],
                                         rig.fw.stats(IMU)["stack_max_bytes"])}
    return out


def speed() -> dict:
    """Simulated seconds per second of this process's CPU time (wall time on a shared
    machine says more about the neighbours), both cores, 2 ms steps from Python."""
    out = {}

    def timed(fn, sim_s: float) -> float:
        c0 = time.process_time()
        fn()
        return round(sim_s / (time.process_time() - c0), 2)

    fw = FirmwareBoards(build=False)
    out["boot_idle_x_realtime"] = timed(lambda: [fw.advance(k * 2 * MS) for k in range(1, 1001)],
                                        2.0)
    rig = _rig()
    rig.run(10)
    rig.arm()
    out["spin_250_hz_x_realtime"] = timed(lambda: rig.run(2000, spin=(100, 100, 100, 100)), 2.0)
    from holofc.sim.world.fw_flight import FlightConfig, fly

    c0 = time.process_time()
    s = fly(FlightConfig("hover", 4.0, "firmware"))
    out["hover_flight_x_realtime"] = round(4.0 / (time.process_time() - c0), 2)
    out["hover_flight_x_realtime_wall"] = s["realtime_factor"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--uc-elf", type=Path, default=None)
    p.add_argument("--host-baud", type=int, default=None)
    p.add_argument("--proto-version", type=int, default=3,
                   help="VERSION byte of the hostile headers (2 for a v2 ELF, 1 for v1)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--only", default=None,
                   help="comma-separated: motor_stop,writes,cycles,isrs,hostile,loop_max,speed")
    args = p.parse_args(argv)
    build_firmware("sim")
    parts = {"motor_stop": motor_stop, "writes": writes_per_second, "cycles": cycles,
             "isrs": isrs,
             "hostile": lambda: hostile_bytes(args.uc_elf, args.host_baud, args.proto_version),
             "loop_max": loop_max, "speed": speed}
    want = args.only.split(",") if args.only else list(parts)
    res = {k: parts[k]() for k in want}
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for k, v in res.items():
            print(f"== {k}")
            for kk, vv in v.items():
                if kk != "raw":
                    print(f"   {kk}: {vv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
