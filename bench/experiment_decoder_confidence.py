"""Sign vs range decoding, and the ROC AUC of the per-query confidence, on the
synthetic scene of docs/architecture.md (make_scene(3000, 1000, d=256)), five seeds.

    python bench/experiment_decoder_confidence.py [--seeds 5] [--only decoders|confidence]

Seed s: scene seed s and random_state s.  Prints medians over seeds (and [min, max]).
"""
import argparse

import numpy as np

from sasse import SASSE
from sasse.evaluation import confidence_auc, pose_errors
from sasse.synthetic import make_scene


def fmt(values, spec):
    v = np.asarray(values)
    return f"{np.median(v):{spec}} [{v.min():{spec}}, {v.max():{spec}}]"


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", choices=["decoders", "confidence"])
    args = ap.parse_args()
    seeds = range(args.seeds)
    scenes = {s: make_scene(3000, 1000, d=256, seed=s) for s in seeds}

    if args.only != "confidence":
        decoders(scenes, seeds)
    if args.only != "decoders":
        confidence(scenes, seeds)


def decoders(scenes, seeds):
    print("ieee b=16: median translation (m) / rotation (deg) error, median over seeds [min, max]")
    print(f"{'r':>3} {'k':>2}  {'sign t':>22} {'range t':>22}  {'sign r':>22} {'range r':>22}  "
          "seeds range better/worse: t, r")
    for r in (20, 50):
        for k in (1, 4):
            res = {"sign": ([], []), "range": ([], [])}
            for s in seeds:
                sc = scenes[s]
                est = SASSE(r=r, n_clusters=k, precision=16, random_state=s).fit(sc.X_train, sc.poses_train)
                for dec in ("sign", "range"):
                    t, rot = pose_errors(est.set_params(decoder=dec).predict(sc.X_test), sc.poses_test)
                    res[dec][0].append(np.median(t))
                    res[dec][1].append(np.median(rot))
            cmp = []
            for i in (0, 1):
                better = sum(a < b for a, b in zip(res["range"][i], res["sign"][i]))
                worse = sum(a > b for a, b in zip(res["range"][i], res["sign"][i]))
                cmp.append(f"{better}/{worse}")
            print(f"{r:>3} {k:>2}  {fmt(res['sign'][0], '.3f'):>22} {fmt(res['range'][0], '.3f'):>22}  "
                  f"{fmt(res['sign'][1], '.1f'):>22} {fmt(res['range'][1], '.1f'):>22}  {', '.join(cmp)}")



def confidence(scenes, seeds):
    print("\nconfidence ROC AUC (below- vs above-median error), median over seeds [min, max]")
    print(f"{'model':<28} {'k':>2}  {'translation':>22} {'rotation':>22}")
    models = [("ieee b=16 r=50 sign", dict(r=50, precision=16)),
              ("ieee b=16 r=50 range", dict(r=50, precision=16, decoder="range")),
              ("ieee b=16 r=20 sign", dict(r=20, precision=16)),
              ("gray b=10 r=50", dict(r=50, precision=10, encoding="gray")),
              ("continuous", dict(encoding="continuous"))]
    for name, kw in models:
        for k in (1, 4):
            at, ar = [], []
            for s in seeds:
                sc = scenes[s]
                est = SASSE(n_clusters=k, random_state=s, **kw).fit(sc.X_train, sc.poses_train)
                poses, conf = est.predict_with_confidence(sc.X_test)
                auc = confidence_auc(conf, *pose_errors(poses, sc.poses_test))
                at.append(auc["translation"])
                ar.append(auc["rotation"])
            print(f"{name:<28} {k:>2}  {fmt(at, '.3f'):>22} {fmt(ar, '.3f'):>22}")


if __name__ == "__main__":
    main()
