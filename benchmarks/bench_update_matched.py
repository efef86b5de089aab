"""``MatchedFilter.update`` from Python: the specialised closure beside its wrapper run as written.

    python benchmarks/bench_update_matched.py      # 2,000 calls each, best of 7 rounds

``matched.make_update`` calls ``matched_predict`` and ``matched_update`` (36 and 37 arguments);
what ``update`` runs is its copy with both inlined and the flags of the model's optional parts
folded where they are off (estimators/rewrite.py). The loops take turns within each round, so a
burst of load from elsewhere hits them alike; the figure is the best round in CPU time, for a
plain model (no lever arm, held readings or adaptive variance) and for every branch on. The two
give the same bits (asserted here; tests/test_specialize.py holds it too).
"""

from __future__ import annotations

import gc
import time

import numpy as np

from tiltfusion.estimators import matched
from tiltfusion.estimators.matched import MatchedParams
from tiltfusion.reference.matched import EVERY_BRANCH

PLAIN = MatchedParams(q_angle=1e-3, q_drift=1e-4, incl_var=0.05, incl_corr_s=0.2, incl_lag_s=0.05)


def best_us(update, gyro, incl, dt=0.005, rounds=7) -> float:
    best = float("inf")
    for _ in range(rounds):
        t0 = time.process_time()
        for g, z in zip(gyro, incl):
            update(g, z, dt)
        best = min(best, time.process_time() - t0)
    return best / len(gyro) * 1e6


def main() -> None:
    rng = np.random.default_rng(0)
    gyro, incl = rng.normal(0, 5, 2000).tolist(), rng.normal(0, 1, 2000).tolist()
    gc.disable()
    for name, p in (("plain model", PLAIN), ("every branch", EVERY_BRANCH)):
        plain = matched.make_update(*p.initial_state(), *p.constants())[0]
        fast = matched._stream_update(p.initial_state(), p.constants())[0]
        check = matched.make_update(*p.initial_state(), *p.constants())[0], \
            matched._stream_update(p.initial_state(), p.constants())[0]
        assert [check[0](g, z, 0.005) for g, z in zip(gyro, incl)] == \
            [check[1](g, z, 0.005) for g, z in zip(gyro, incl)], "not the same bits"
        a = b = float("inf")
        for _ in range(3):
            a = min(a, best_us(plain, gyro, incl))
            b = min(b, best_us(fast, gyro, incl))
        print(f"{name}: as written {a:.2f} us, specialised {b:.2f} us, ratio {b / a:.3f}")


if __name__ == "__main__":
    main()
