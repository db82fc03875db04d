"""Run a mutation campaign and judge every file (the oracle's rules, oracle.py)."""
from __future__ import annotations

import re
from collections import Counter, defaultdict
from pathlib import Path

import base_files
import mutate
import oracle
import reference_parser as rp

#: Rules of the reference parser that the library's reader does not check: a file
#: that breaks one of them and loads is a *known* disagreement, listed and counted but
#: not a failure; each has its own strict-xfail test in test_attack.py, which flips
#: when the reader checks it.  Any other disagreement fails the campaign.
KNOWN_LAX = {
    "LMPQ.dim": "the PQ codebook's m dsub is not checked against the map feature's dimension",
}
#: Refusals by the library of files the reference accepts, known: (message pattern, why).
KNOWN_STRICT: list = []
#: Untyped errors the library is known to raise: (type, pattern in the traceback, why).
KNOWN_UNTYPED: list = []
#: Refusals known not to name the file and the byte: (message pattern, why).
KNOWN_VAGUE: list = []


def vague(r: dict) -> bool:
    """A refusal names the file and the byte offset: ``<file>: byte <n>: ...``."""
    return not r["message"].startswith(f"{r['path']}: byte ")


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
