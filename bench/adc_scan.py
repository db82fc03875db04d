"""ADC 2-NN scan time of pq_search_2nn: 1,000 RootSIFT-like queries against n landmarks
(PQ 16 x 6), the distinct second neighbour at 0.05 m, median of 7 calls in CPU seconds of
the calling thread.  One JSON line: median_ms and a checksum of the neighbours (equal
checksums: equal results across builds).

Run: OMP_NUM_THREADS=1 python bench/adc_scan.py 2000   (A/B: alternate two venvs' pythons)
"""
import json
import sys
import time

import numpy as np

from sasse._core import landmarks as lmk
from sasse.landmarks.pq import encode_pq, train_pq

rng = np.random.default_rng(0)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
D = np.sqrt(rng.dirichlet(np.full(128, 0.3), size=n)).astype(np.float32)
C = train_pq(D, 16, 6)
codes = encode_pq(C, D)
P = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
Q = np.sqrt(np.random.default_rng(5).dirichlet(np.full(128, 0.3), size=1000)).astype(np.float32)
cb = lmk.PqCodebook(C)
ts = []
for _ in range(7):
    t0 = time.thread_time()
    idx, d2 = lmk.pq_search_2nn(cb, codes, Q, None, positions=P, separation=0.05)
    ts.append(time.thread_time() - t0)
print(json.dumps({"n": n, "median_ms": 1e3 * float(np.median(ts)), "checksum": int(idx.sum())}))
