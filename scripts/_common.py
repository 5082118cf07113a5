"""What every command-line script does first: make the repository's packages importable when
the scripts run from a checkout without installation, and default to headless EGL rendering.

Everything else the scripts share lives in the packages (``intent.fileio`` for files and run
metadata, ``envs`` for what joins the simulator and the decoders).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("MUJOCO_GL", "egl")
