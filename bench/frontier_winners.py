"""The frontier's per-budget winners table, recomputed from a committed frontier CSV
(``docs/results/<scene>/frontier/frontier.csv``) with the current rule
(:func:`sasse.experiments.standard.budget_winners`: ties counted as ties), printed as
the markdown that ``sasse experiment frontier`` writes.

    python bench/frontier_winners.py docs/results/room/frontier/frontier.csv
"""
import csv
import sys

from sasse.experiments.registry import Section
from sasse.experiments.standard import winners_section

NUMERIC = ("storage_bytes", "median_t_m", "median_r_deg", "median_t_min", "median_t_max", "median_r_min",
           "median_r_max")


def read_rows(path):
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            for k in NUMERIC:
                r[k] = float(r[k]) if r.get(k) not in (None, "") else None
            rows.append(r)
    return rows


if __name__ == "__main__":
    sec = Section("winners")
    winners_section(sec, read_rows(sys.argv[1]))
    print(sec.markdown(".").split("\n", 1)[1].strip())
