import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
TEELOP = ROOT / ".venv" / "bin" / "teleop"

# slave and master record every run by default (runs/<role>-<robot>-<time>): nodes that tests start without
# --record write under a temporary folder, never into the checkout's runs/
os.environ.setdefault("TELEOP_RUNS_DIR", tempfile.mkdtemp(prefix="teleop-test-runs-"))
