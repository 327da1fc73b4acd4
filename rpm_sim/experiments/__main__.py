"""``python -m rpm_sim.experiments`` is ``umd_experiment``."""
from __future__ import annotations

import sys

from rpm_sim.experiments import main

sys.exit(main())
