"""Print the per-claim and the family's verdicts of the run folders under a results folder, without writing anything:
every comparison that `python -m lego collect` would discuss, adjusted together (Holm–Bonferroni, then
Benjamini–Hochberg), the claims whose verdict the family changes, and each ablation's IoU interval half-widths.

    PYTHONPATH=$PWD .venv/bin/python scripts/family_verdicts.py [RESULTS_DIR] [PRESET]
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

from lego.experiments import collect, discussion
from lego.experiments.ablations import ABLATIONS


def main(results: Path, preset: str) -> None:
    paper = collect.load_paper(collect.PAPER_DIR)
    tables = [collect.build_table(n, results, paper, preset) for n in ABLATIONS if (results / n).is_dir()]
    for method in ("holm", "benjamini-hochberg"):
        family = discussion.family_of(tables, method)
        flat = [c for cs in family.comparisons.values() for c in cs]
        print(f"{method}: {family.size} comparisons; per claim {dict(Counter(c.verdict for c in flat))}; "
              f"adjusted {dict(Counter(c.adjusted_verdict for c in flat))}")
        for name, cs in family.comparisons.items():
            for c in cs:
                if c.adjusted_verdict is not None and c.verdict != c.adjusted_verdict:
                    print(f"  {name}: {c.setting} − {c.reference}, {c.metric} at {c.views}: {c.interval.text()} "
                          f"p = {c.interval.p_value:.4f}, adjusted {c.adjusted_p:.4f}: {c.verdict} → {c.adjusted_verdict}")
    for name, cs in family.comparisons.items():
        widths = [c.interval.half_width for c in cs if c.metric == "iou" and c.interval is not None]
        if widths:
            print(f"{name}: IoU half-widths {min(widths):.3f} to {max(widths):.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "results"), sys.argv[2] if len(sys.argv) > 2 else "small")
