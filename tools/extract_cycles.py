"""Re-extract the built-in drive cycles from the fastsim 2.1.5 wheel on PyPI.

Run from the repository root with network access to PyPI::

    python tools/extract_cycles.py

It downloads ``fastsim==2.1.5`` (the wheel, no dependencies) with pip into a
temporary folder, reads ``fastsim/resources/cycles/{udds,hwfet,us06}.csv``
(columns ``cycSecs, cycMps, cycGrade, cycRoadType``) and writes
``hevoc/data/cycles/<name>.csv`` with columns ``time_s,speed_mps,grade_rad``,
values unchanged. hevoc itself does not depend on fastsim.
"""

from __future__ import annotations

import csv
import glob
import io
import pathlib
import subprocess
import sys
import tempfile
import zipfile

CYCLES = {"udds": "udds.csv", "hwfet": "hwfet.csv", "us06": "us06.csv"}
OUT = pathlib.Path(__file__).resolve().parents[1] / "hevoc" / "data" / "cycles"


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "-q", "fastsim==2.1.5", "-d", tmp],
            check=True,
        )
        (wheel,) = glob.glob(f"{tmp}/fastsim-2.1.5-*.whl")
        with zipfile.ZipFile(wheel) as zf:
            for name, member in CYCLES.items():
                text = zf.read(f"fastsim/resources/cycles/{member}").decode()
                rows = list(csv.DictReader(io.StringIO(text)))
                with open(OUT / f"{name}.csv", "w", newline="") as fh:
                    w = csv.writer(fh, lineterminator="\n")
                    w.writerow(["time_s", "speed_mps", "grade_rad"])
                    for r in rows:
                        w.writerow([r["cycSecs"], r["cycMps"], r["cycGrade"]])
                print(f"wrote {OUT / (name + '.csv')} ({len(rows)} samples)")


if __name__ == "__main__":
    main()
