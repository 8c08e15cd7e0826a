"""Worst per-stage (per-tick in the daemon) times of a trajectory file's parse and fit,
for a 2000-waypoint random walk (docs/trajectories.md). Works on trees before the staged
parse (then the parse is one stage, as it was in the request's tick).

    .venv/bin/python tools/trajfit_stage_times.py
"""
import time

import numpy as np

from holofc.control import trajfile


def _run(gen):
    st = []
    while True:
        t0 = time.perf_counter()
        try:
            next(gen)
        except StopIteration as stop:
            st.append(time.perf_counter() - t0)
            return st, stop.value
        st.append(time.perf_counter() - t0)


def main(n: int = 2000, reps: int = 3) -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(np.r_[0, rng.uniform(0.05, 0.2, n - 1)])
    p = np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0)
    rpy = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    path = "/tmp/trajfit_stage_times.csv"
    trajfile.write_csv(path, t, p, rpy)
    text = open(path).read()
    print(f"{n} waypoints, {len(text)} bytes")
    for _ in range(reps):
        if hasattr(trajfile, "parse_staged"):
            ps, wp = _run(trajfile.parse_staged(text))
        else:
            t0 = time.perf_counter()
            wp = trajfile.parse_csv(text)
            ps = [time.perf_counter() - t0]
        _, gen = trajfile.FileTrajectory.staged(wp)
        fs, _ = _run(gen)
        print(f"parse: {len(ps)} stages, worst {max(ps) * 1e3:.2f} ms, total "
              f"{sum(ps) * 1e3:.2f} ms; fit: {len(fs)} stages, worst {max(fs) * 1e3:.2f} ms, "
              f"total {sum(fs) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
