"""`snakemake --lint` of workflow/Snakefile: exit 0 when every finding is one the Snakefile allows with a reason.

    python scripts/lint_workflow.py      (make test runs it)

A finding is allowed by a line `# lint-allowed: <its title, without the final colon>: <reason>` in workflow/Snakefile;
any other finding is printed and fails (exit 1).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SNAKEFILE = ROOT / "workflow" / "Snakefile"
# the tiny configuration: parsing it needs no dataset (nor the `small` one a fresh clone lacks)
CONFIG = ["--config", "preset=tiny", "data=data/synthetic-tiny"]


def allowed_titles() -> dict[str, str]:
    out = {}
    for line in SNAKEFILE.read_text().splitlines():
        m = re.match(r"#\s*lint-allowed:\s*(.+?):\s+(.+)$", line)
        if m:
            out[m.group(1).rstrip(".")] = m.group(2)
    return out


def findings(text: str) -> list[tuple[str, str]]:
    """[(rule or 'workflow', finding title)] of snakemake --lint's text output."""
    found, where = [], "workflow"
    for line in text.splitlines():
        m = re.match(r"Lints for (?:rule )?(.+?) \(line", line)
        if m:
            where = m.group(1)
        m = re.match(r"\s+\* (.+?):?$", line)
        if m:
            found.append((where, m.group(1).rstrip(":").rstrip(".")))
    return found


def main() -> int:
    proc = subprocess.run([sys.executable, "-m", "snakemake", "--snakefile", str(SNAKEFILE), "--directory", str(ROOT),
                           "--lint", *CONFIG], capture_output=True, text=True, cwd=ROOT)
    text = proc.stdout + proc.stderr
    if proc.returncode not in (0, 1) or ("Lints for" not in text and proc.returncode != 0):
        print(f"scripts/lint_workflow.py: snakemake --lint failed (exit {proc.returncode}):\n{text[-2000:]}",
              file=sys.stderr)
        return 1
    allowed = allowed_titles()
    bad = [(w, t) for w, t in findings(text) if not any(t.startswith(a) for a in allowed)]
    for where, title in bad:
        print(f"workflow lint: {where}: {title}", file=sys.stderr)
    n = len(findings(text))
    print(f"snakemake --lint: {n} finding(s), {n - len(bad)} allowed with a reason in workflow/Snakefile, "
          f"{len(bad)} not")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
