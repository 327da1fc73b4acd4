"""``python -m umd_run.experiments`` is ``umd_experiment``."""
from __future__ import annotations

import sys

from umd_run.experiments import main

sys.exit(main())
