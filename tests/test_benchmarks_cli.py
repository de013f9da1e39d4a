"""benchmarks/sweep_throughput.py refuses an unknown --only name with one line and exit 2
before it runs or writes anything (a typo used to run nothing and overwrite the stored
results JSON with an empty table)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_only_name_is_one_line_exit_2_and_writes_nothing(tmp_path):
    out = tmp_path / "r.json"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sweep_throughput.py"),
                        "--only", "C,jaxsync_frition", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "jaxsync_frition" in lines[0] and "jaxsync_friction" in lines[0]
    assert p.stdout == "" and not out.exists()
