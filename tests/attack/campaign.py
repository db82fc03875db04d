"""Run a mutation campaign and judge every file (the oracle's rules, oracle.py)."""
from __future__ import annotations

import re
from collections import Counter, defaultdict
from pathlib import Path

import base_files
import mutate
import oracle
import reference_parser as rp

#: Rules of the reference parser that today's library readers do not check: a file
#: that breaks one of them and loads is a *known* disagreement, listed and counted but
#: not a failure; each has its own strict-xfail test in test_attack.py, which flips
#: when the readers move into C++.  Any other disagreement fails the campaign.
KNOWN_LAX = {
    "reserved.header": "reserved header bytes (45..59; 27 in 1.0; 44 before 1.2) are not checked",
    "reserved.part": "the reserved u32 of PART is not checked",
    "padding.missing": "a last section without its padding loads",
    "padding.nonzero": "padding bytes are not checked",
    "VLAD.D_local": "the VLAD's D is not checked against its local feature's length",
    "FISH.D_local": "the FISH's D is not checked against its local feature's length",
    "FISH.max_features": "Python's FISH reader takes max_features >= 2^31 (then OpenCV fails at localize)",
    "CAMK.finite": "Python's CAMK reader takes an infinite fx or fy",
    "CAMK.side_cap": "Python's CAMK reader takes a width or height >= 2^20",
    "LMKS.max_features": "Python's LMKS reader takes max_features > 2^24",
    "LMKS.max_features_zero": "max_features = 0 loads; every localize then fails",
    "LMPQ.dim": "the PQ codebook's m dsub is not checked against RootSIFT's 128",
    "STAT.reserved": "read_stats does not check the reserved u32",
    "STAT.model": "read_stats does not check k, d, L against the model",
    "STAT.arrays": "read_stats takes any array list it can reshape",
    "STAT.json_types": "read_stats takes JSON values of the wrong type",
    "STAT.trailing": "read_stats takes bytes after the arrays",
    "STAT.padding": "read_stats does not check padding",
    "STAT.finite": "read_stats takes NaN and Inf statistics",
    "STAT.labels": "read_stats takes labels >= k",
}
#: Refusals by the library of files the reference accepts, known: (message pattern, why).
KNOWN_STRICT = [
    (r"FISH section: option bits must be a subset of 0x3, local kind in 0\.\.2",
     "Python's FISH reader refuses local kinds 3 (AKAZE) and 4 (BRISK), which the doc allows"),
]

#: Untyped errors the library is known to raise: (type, pattern in the traceback, why).
KNOWN_UNTYPED = [
    ("IndexError", r"incremental\.py.*read_stats[\s\S]*s\.n = ns\[j\]",
     "read_stats indexes the JSON's n by part before checking its length (IndexError)"),
    ("MemoryError", r"incremental\.py.*read_stats[\s\S]*PartStats\(d, L\)",
     "read_stats allocates PartStats(d, L) from the JSON's d and L before checking them (MemoryError)"),
]

#: A refusal names what was wrong: a FormatError the file and the byte offset
#: (``<file>: byte <n>: ...``), any other error the file or the section it comes from.
NAMES_A_SECTION = re.compile(r"\b(VLAD|FISH|LOCF|CAMK|LMPQ|LMKS|STAT)\b|descriptor section")
#: Refusals known to name neither: (message pattern, why).
KNOWN_VAGUE = [
    (r"^codebook must be finite$", "the C++ VLAD reader says 'codebook must be finite': no section, no file"),
    (r"^GMM weights and variances must be positive", "Python's FISH reader says 'GMM weights ...': no section"),
    (r"^landmarks: positions must be finite$",
     "an LMKS centre that overflows float32 is refused by the LandmarkMap constructor: no section, no byte"),
    (r"^cannot reshape array", "read_stats lets numpy's reshape error out: no section, no byte"),
]


def vague(r: dict) -> bool:
    if r["error_type"] == "FormatError":
        return not r["message"].startswith(f"{r['path']}: byte ")
    return not (NAMES_A_SECTION.search(r["message"]) or r["message"].startswith(f"{r['path']}: "))


def reference_verdict(data: bytes):
    """``("accepted", summary)`` or ``("refused", rule)``; a parser bug is ``("error", text)``."""
    try:
        return "accepted", oracle.summary_of_reference(rp.parse(data))
    except rp.Refused as e:
        return "refused", e.rule
    except Exception as e:   # noqa: BLE001 - a bug of the reference itself
        return "error", f"{type(e).__name__}: {e}"


def judge(m, r: dict) -> tuple:
    """``(kind, text)``: kind "ok", "known" (text = the rule or pattern) or "fail"."""
    if r["status"] in ("crash", "hang"):
        return "fail", f"{r['status']} {r.get('signal') or ''} {r.get('stderr', '')[-300:]}"
    ref, detail = reference_verdict(m.data)
    if ref == "error":
        return "fail", f"the reference parser raised {detail}"
    if r["status"] == "refused":
        et = r["error_type"]
        if et in oracle.ENVIRONMENT_ERRORS:
            return "ok", "environment"
        for t, pat, _ in KNOWN_UNTYPED:
            if et == t and re.search(pat, r.get("trace") or ""):
                return "known", t
        if et not in oracle.ALLOWED_ERRORS:
            return "fail", f"untyped error {et}: {r['message']} {r.get('trace') or ''}"
        if vague(r):
            for pat, _ in KNOWN_VAGUE:
                if re.search(pat, r["message"]):
                    return "known", pat
            return "fail", f"a refusal that does not say where: {et}: {r['message']}"
        if ref == "refused":
            return "ok", "both refuse"
        for pat, _ in KNOWN_STRICT:
            if re.search(pat, r["message"]):
                return "known", pat
        return "fail", f"the library refuses ({et}: {r['message']}), the reference accepts"
    if ref == "refused":
        if detail in KNOWN_LAX:
            return "known", detail
        return "fail", f"the library accepts, the reference refuses: {detail}"
    diff = oracle.differences(detail, r["summary"])
    if diff:
        return "fail", f"both accept, content differs in {diff}"
    if r["roundtrip"]:
        return "fail", f"round trip: {r['roundtrip']}"
    return "ok", "both accept"


def prepare(bases: dict, folder: Path, per_target: int, root: int) -> list:
    """``[(base name, Mutation, path)]``: ``per_target`` mutations of every base per
    target section (base_files.TARGETS), written in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = []
    for number, (name, targets) in enumerate(base_files.TARGETS.items()):
        for tag in targets:
            for m in mutate.mutations(bases[name], tag, per_target, (root, number)):
                p = folder / f"{name}-{len(cases)}.sasse"
                p.write_bytes(m.data)
                cases.append((name, m, p))
    return cases


def judge_all(cases: list, results: list) -> dict:
    """``{"n", "failures": [text], "known": {rule: [case]}, "counts": Counter}``."""
    failures, known, counts = [], defaultdict(list), Counter()
    for (name, m, p), r in zip(cases, results):
        kind, text = judge(m, r)
        counts[(kind, r["status"])] += 1
        if kind == "fail":
            failures.append(f"{name} {m}: {text}")
        elif kind == "known":
            known[text].append(f"{name} {m}")
    return {"n": len(cases), "failures": failures, "known": dict(known), "counts": counts}


def run(bases: dict, folder: Path, per_target: int, root: int) -> dict:
    """Mutate, load in child processes, judge (:func:`prepare`, :func:`judge_all`)."""
    cases = prepare(bases, folder, per_target, root)
    res = judge_all(cases, oracle.run_files([p for _, _, p in cases]))
    for _, _, p in cases:
        p.unlink()
    return res


def report(res: dict) -> str:
    lines = [f"{res['n']} mutated files: " + ", ".join(f"{k[0]}/{k[1]} {v}" for k, v in sorted(res["counts"].items()))]
    for rule, cases in sorted(res["known"].items()):
        why = KNOWN_LAX.get(rule) or dict(KNOWN_STRICT + KNOWN_VAGUE).get(rule) or \
            dict((t, w) for t, _, w in KNOWN_UNTYPED).get(rule, rule)
        lines.append(f"known ({len(cases)}): {why}; e.g. {cases[0]}")
    lines += [f"FAIL {f}" for f in res["failures"]]
    return "\n".join(lines)
