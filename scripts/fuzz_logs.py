"""The long fuzz of the log formats: mutated .mat, Parquet and CSV logs through ``replay``.

Builds one valid log of each format (MATLAB v4, v5, compressed v5, v7.3; Parquet; a CSV the tool
wrote and a foreign one), mutates each ``--per-format`` times (bytes flipped, the file cut, a
block repeated or removed, 32-bit fields set to extreme integers; seeded), and runs ``twinrotor
replay`` on every mutant through the command line's boundary in this process. Prints how many
exited 0, 1 and 2, and every mutant that exited otherwise, printed more than one error line, or
raised past the boundary (exit 1 if any). The suite runs a deterministic sample of 378
(tests/test_bounds.py).

    python scripts/fuzz_logs.py --per-format 500 --seed 1
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import logmutants  # noqa: E402  (the logs and mutations the fuzz test uses)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-format", type=int, default=500, help="mutants per format (default 500)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    import warnings

    from twinrotor import cli
    from twinrotor.cli import common

    warnings.simplefilter("ignore")
    parser = cli._parser()
    rng = np.random.default_rng(args.seed)
    counts, bad, t0 = {}, [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, base in logmutants.bases(d).items():
            for i, data in enumerate(logmutants.mutants(base.read_bytes(), rng, args.per_format)):
                f = d / f"m-{name}"
                f.write_bytes(data)
                out, err = io.StringIO(), io.StringIO()
                try:
                    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                        a = parser.parse_args(["replay", str(f)])
                        a.debug = False
                        rc = common.run_command(a.func, a)
                except BaseException as exc:  # noqa: BLE001  (past the boundary: the failure)
                    rc = f"raised {type(exc).__name__}: {exc}"
                lines = [ln for ln in err.getvalue().splitlines()
                         if not ln.startswith("twinrotor: warning:")]
                counts[rc if isinstance(rc, int) else "raised"] = counts.get(
                    rc if isinstance(rc, int) else "raised", 0) + 1
                if rc not in (0, 1, 2) or rc == 2 and len(lines) != 1:
                    bad.append((name, i, rc, lines[:3]))
    n = args.per_format * 7
    print(f"{n} mutated logs in {time.perf_counter() - t0:.1f} s: exit status counts "
          f"{dict(sorted(counts.items(), key=str))}")
    for b in bad:
        print("FAIL", *b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
