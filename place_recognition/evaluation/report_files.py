"""The files a report writes and the titles its report.md opens with: what an output check needs before any
work (no plotting library imported), so a folder of the user's own is never written over."""
from __future__ import annotations

EVALUATION_TITLE = '# Place recognition evaluation'
LIVE_TITLE = '# Bag replay into the live nodes'
TITLES = (EVALUATION_TITLE, LIVE_TITLE)

FIGURES = ('fig4_confidence.png', 'fig5_gdas.png', 'fig7_cascade.png', 'risk_coverage.png', 'confusion.png')
EVALUATION_FILES = ('report.md', *FIGURES, 'novelty.png', 'temporal.png')   # `evaluate`, `experiment`
LIVE_FILES = ('report.md', 'timeline.png', 'latency.png')                   # `replay`
