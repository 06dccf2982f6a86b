import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

KR800 = str(ROOT / "urdf" / "kr800_r2800_2" / "kr800_r2800_2.urdf")
KR560 = str(ROOT / "urdf" / "kr560_r3100_2" / "kr560_r3100_2.urdf")
TITAN_AVAILABLE = (ROOT / "urdf" / "kr1000_titan" / "robot.yaml").is_file()
