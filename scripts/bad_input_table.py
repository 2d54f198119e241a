"""Run the bad-input suite (tests/test_bad_input.py) case by case and print the markdown table for
docs/bad_input.md (``--json`` for JSON): case, exit status, message, and the counts of tracebacks and signals.

Command cases run as ``python -m tilegen_mi ...`` processes (real exit statuses and signals); loader cases
run in this process.

    PYTHONPATH=. python scripts/bad_input_table.py [--json] [-k SUBSTRING]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import test_bad_input as suite  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("-k", default="", help="only cases whose id contains this")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        inputs = suite.build_inputs(Path(d) / "inputs")
        for i, case in enumerate(c for c in suite.CASES if a.k in c.id):
            t = Path(d) / f"case{i:03d}"
            suite._prepare(case, t)
            before = suite.snapshot(inputs, t)
            if case.call is None:
                code, err = suite.run_subprocess(case, inputs, t)
            else:
                code, err = suite.run_in_process(case, inputs, t)
            problems = suite.check(case, code, err, before, suite.snapshot(inputs, t))
            msg = suite._message(err).replace(str(inputs), "IN").replace(str(t), "OUT")
            rows.append({"case": case.id, "exit": code, "message": msg, "traceback": "Traceback" in err,
                         "signal": code < 0, "ok": not problems, "problems": problems})
    summary = {"cases": len(rows), "passed": sum(r["ok"] for r in rows),
               "tracebacks": sum(r["traceback"] for r in rows), "signals": sum(r["signal"] for r in rows)}
    if a.json:
        print(json.dumps({"summary": summary, "cases": rows}, indent=1))
    else:
        print("| case | exit | message |\n|---|---|---|")
        for r in rows:
            m = r["message"].replace("|", "\\|")
            print(f"| {r['case']} | {r['exit']} | {m}{'' if r['ok'] else ' **FAIL: ' + '; '.join(r['problems']) + '**'} |")
        print(f"\n{summary['cases']} cases, {summary['passed']} as expected; tracebacks {summary['tracebacks']}, "
              f"signals {summary['signals']}.")
    return 0 if summary["passed"] == summary["cases"] else 1


if __name__ == "__main__":
    sys.exit(main())
