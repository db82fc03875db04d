"""Rows of a bench/triangulation_gap.py log (stderr lines), for a run stopped before it wrote its JSON."""
import json, re, sys
rows, cur = [], None
for line in open(sys.argv[1]):
    m = re.match(r"(\w+) (\S+): pool (\d+) landmarks \((\d+) observations\) in ([\d.]+) s, depth-consistency error median ([\d.]+) m, p90 ([\d.]+) m", line)
    if m:
        cur = {"scene": m[1], "source": m[2], "pool_landmarks": int(m[3]), "pool_observations": int(m[4]), "build_s": float(m[5]),
               "error_p50_m": float(m[6]), "error_p90_m": float(m[7])}
        continue
    m = re.match(r"\s+(\d+x\d+): (\d+) landmarks, ([\d,]+) B: ([\d.]+)% within 5 cm / 5 deg, refined ([\d.]+)%", line)
    if m and cur:
        rows.append({**cur, "pq": m[1], "landmarks": int(m[2]), "map_bytes": int(m[3].replace(",", "")),
                     "within_5cm_5deg": float(m[4]) / 100, "refined": float(m[5]) / 100})
print(json.dumps({"meta": {"source": "parsed from the log of " + sys.argv[2]}, "rows": rows}, indent=1))
