"""Run every benchmark in this folder, one after the other (``make bench``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPTS = ["bench_filter.py", "bench_flow.py", "bench_analyze.py", "bench_window.py", "bench_batch.py",
           "bench_streaming.py", "bench_jaw_map.py", "bench_flicker.py", "bench_stimulus_codes.py",
           "bench_interference.py", "bench_spectroscopy.py"]


def main() -> int:
    here = Path(__file__).resolve().parent
    failed = []
    for name in SCRIPTS:
        print(f"\n=== {name}", flush=True)
        if subprocess.call([sys.executable, str(here / name)]) != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
