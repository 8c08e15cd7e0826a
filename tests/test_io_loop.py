"""All io pieces in one loop, shaped like the daemon: 500 Hz timerfd tick, two serial
links on ptys (one fed at 250 Hz), mocap over Zenoh at 200 Hz, flight log, watchdog.

Asserts counts (ticks, bytes, samples, rows, pings), not timing precision.
"""

import asyncio
import os
import socket

import pytest

from holofc.flightlog import FlightLog, read_flightlog
from holofc.io.sdnotify import SdNotifier
from holofc.io.serial_link import SerialLink
from holofc.io.timer import PeriodicTimer
from holofc.io.zenoh_session import LatestSlot, LoopInbox, keys, make_config, open_session

pytestmark = pytest.mark.integration


def _pty_behind_symlink(path):
    master, slave = os.openpty()
    slave_path = os.ttyname(slave)
    os.close(slave)
    os.set_blocking(master, False)
    os.symlink(slave_path, path)
    return master


def test_daemon_shaped_loop(tmp_path):
    k = keys("holo1")
    imu_path, uc_path = str(tmp_path / "imu"), str(tmp_path / "uc")
    imu_master, uc_master = _pty_behind_symlink(imu_path), _pty_behind_symlink(uc_path)
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.setblocking(False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    vehicle = open_session(make_config(listen=f"tcp/127.0.0.1:{port}"))
    mocap = open_session(make_config(connect=f"tcp/127.0.0.1:{port}"))
    n_ticks = 500
    stats = {"imu_bytes": 0, "imu_frames_sent": 0, "poses": 0, "params": [], "states": []}

    async def main():
        loop = asyncio.get_running_loop()
        sd = SdNotifier(environ={"NOTIFY_SOCKET": str(tmp_path / "notify"),
                                 "WATCHDOG_USEC": "400000"})
        pose = LatestSlot()
        vehicle.declare_subscriber(k.mocap_pose, pose)
        vehicle.declare_subscriber(k.param, LoopInbox(loop, stats["params"].append))

        def on_imu(data, t_ns):
            stats["imu_bytes"] += len(data)  # the daemon: decoder.feed(data, t_ns)

        imu = SerialLink(imu_path, on_imu, on_state=lambda up, why: stats["states"].append(up))
        uc = SerialLink(uc_path, lambda d, t: None)
        assert imu.start() and uc.start()
        sd.ready("links up")
        log = FlightLog(str(tmp_path / "flight.mcap"), ["tick", "pose_age_s", "imu_bytes"])
        done = loop.create_future()
        last_pose_ns = 0

        def tick(tick_index, expirations, t_ns):
            nonlocal last_pose_ns
            got = pose.take()
            if got is not None:
                stats["poses"] += 1
                last_pose_ns = got[1]
                if stats["poses"] == 1:  # the path is up: the ground station retunes
                    mocap.put(k.param_key("k_p"), b"2.5")
            uc.write(b"\x7e\x01\x02\x03")  # the command frame of this tick
            log.append(t_ns, [float(tick_index), (t_ns - last_pose_ns) / 1e9,
                              float(stats["imu_bytes"])])
            sd.watchdog_due(t_ns)
            if tick_index >= n_ticks - 1 and not done.done():
                done.set_result(None)

        # The emulated IMU board: a 250 Hz frame into the pty, from this loop too; a
        # stalled loop writes the frames of every expiration it slept through, so the
        # count below depends on the wall time elapsed, not on the machine's load.
        def imu_board(tick_index, expirations, t_ns):
            os.write(imu_master, (b"\x7e" + bytes(11)) * expirations)
            stats["imu_frames_sent"] += expirations

        pub = mocap.declare_publisher(k.mocap_pose)
        mocap_timer = PeriodicTimer(1 / 200, lambda i, e, t: pub.put(b"pose"))
        with PeriodicTimer(0.002, tick) as timer, PeriodicTimer(0.004, imu_board), \
                mocap_timer:
            await asyncio.wait_for(done, timeout=10)
        uc_bytes = b""
        while True:
            try:
                chunk = os.read(uc_master, 65536)
            except BlockingIOError:
                break
            uc_bytes += chunk
        imu.close()
        uc.close()
        log.close()
        sd.stopping()
        return timer, uc_bytes, sd

    try:
        timer, uc_bytes, sd = asyncio.run(main())
    finally:
        mocap.close()
        vehicle.close()
        os.close(imu_master)
        os.close(uc_master)
    # Every deadline accounted for: run, or counted as missed.
    assert timer.wakeups + timer.missed_ticks == timer.tick_index + 1 >= n_ticks
    # >= 1 s of wall time: >= ~250 frames of 12 bytes written; all but the last few
    # (still in the pty when the loop ended) read
    sent = stats["imu_frames_sent"]
    print(f"imu frames sent {sent}, bytes read {stats['imu_bytes']}, "
          f"missed ticks {timer.missed_ticks}")
    assert sent >= 240
    assert 12 * (sent - 4) <= stats["imu_bytes"] <= 12 * sent
    assert stats["poses"] >= 100  # ~200 Hz, the first ones before the link is up
    assert [p[1] for p in stats["params"]] == [b"2.5"]
    assert len(uc_bytes) == 4 * timer.wakeups  # one command frame per tick, none lost
    data = read_flightlog(str(tmp_path / "flight.mcap"))
    assert len(data) == timer.wakeups and data.complete
    msgs = []
    while True:
        try:
            msgs.append(notify.recv(4096).decode())
        except BlockingIOError:
            break
    notify.close()
    assert msgs[0].startswith("READY=1")
    assert msgs.count("WATCHDOG=1") >= 4  # every 0.2 s of ticks over ~1 s
    assert msgs[-1] == "STOPPING=1"
    assert sd.send_errors == 0
