"""umd_run: the top floor. Runs the whole graph (``umd_graph``), the offline pipeline, the named
scenarios, the thesis's experiments (``umd_experiment``) and the Cramer-Rao bounds.

Nothing below imports it.
"""
from __future__ import annotations

__all__ = ['crlb', 'experiments', 'graph', 'pipeline', 'scenarios']
