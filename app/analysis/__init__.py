"""The study's analysis: per-trial measures, statistics, the report, and a simulated study that checks them.

Why a package of its own: the analysis reads only the export zip (``app/db/export.py``), so anyone with
the shared data gets the same numbers; the one piece the station also runs is :mod:`app.measures`,
which the export uses to write ``measures.csv`` from the same code. docs/ANALYSIS.md has the definitions.
"""

from __future__ import annotations
