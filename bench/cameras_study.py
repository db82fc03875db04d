"""The cameras study on one built-in scene (docs/results.md, "Queries from other cameras"):

    python bench/cameras_study.py SCENE STEP OUT.json

runs sasse.experiments.cameras.camera_rows on /work/data/SCENE (the body of `sasse
experiment cameras`), every STEP-th test frame, model and re-rendered queries cached
under /work/scratch/camera/cache/cameras/SCENE, and writes the rows to OUT.json."""
import json, sys, time
import cv2
cv2.setNumThreads(1)
from pathlib import Path
from sasse.datasets import load_7scenes
from sasse.experiments.cameras import camera_rows

scene, step, out = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
t0 = time.time()
ds = load_7scenes(f"/work/data/{scene}")
rows, model = camera_rows(ds, Path("/work/scratch/camera/cache/cameras") / ds.name, step=step, n_jobs=1,
                          log=lambda *a: print(*a, flush=True))
doc = {"command": f"python bench/cameras_study.py {scene} {step} {out} (sasse.experiments.cameras.camera_rows on "
                  f"/work/data/{scene}, every {step}th test frame)",
       "dataset": f"/work/data/{scene}", "model_bytes": Path(model).stat().st_size, "seconds": time.time() - t0,
       "rows": rows}
out.write_text(json.dumps(doc, indent=1))
for r in rows:
    print(r["camera"], f"{r['within_5cm_5deg']:.3f}", f"x{r['ratio_to_native']:.3f}", f"{r['median_cm']:.2f} cm",
          f"{r['median_deg']:.3f} deg", f"refined {r['refined']:.3f}", f"wrong {r['refined_wrong_share']:.4f}",
          f"{r['median_ms']:.0f} ms", flush=True)
