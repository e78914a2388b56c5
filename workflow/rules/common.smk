# The config, validated against the schema; the settings and the plan every rule reads (lego.experiments.graph).
import os
import sys

from lego.base.errors import LegoError
from lego.experiments import graph

try:  # validated against workflow/schemas/config.schema.yaml (lego.experiments.experiment_file.validate)
    G = graph.Graph(config, checkpoints=checkpoints, workflow=workflow)
except LegoError as err:  # the cause in one line, not snakemake.utils.validate's print of the schema and the config
    print(f"snakemake: error: {err}", file=sys.stderr)
    sys.exit(err.exit_code)
S = G.settings
LEGO = G.lego_command  # this Python's `-m lego`, quoted (in the shell lines: a moved .venv is no change of params)
EXPERIMENT = str(G.experiment_file)  # the validated config as the jobs read it: <results>/.sweep/experiment.json
# The rules name it in their shell lines, never in `params:` (Snakemake reruns a job whose params changed): a job is
# its model or stem key, or its run in its results folder, whichever results folder it was asked from.
LOGS = str(S.logs_dir)  # one log per job
BENCH = str(S.benchmarks_dir)  # one Snakemake benchmark (wall time, memory) per job: the run record reads them
RESULTS = S.results
MODELS = S.models
STEMS = S.stems
TUTORIALS = S.tutorials or "results/tutorials"


wildcard_constraints:
    ablation="|".join(G.ablation_names),
    setting=r"[A-Za-z0-9][A-Za-z0-9_.-]*",
    seed=r"[0-9]+",
    key=r"[A-Za-z0-9][A-Za-z0-9_.-]*",
    stem=r"stem-[A-Za-z0-9_.-]+",
    name=r"[0-9][0-9]_[A-Za-z0-9_]+",


def final_outputs(wildcards):
    return G.final_outputs()


G.check_before_run()  # an output on disk that is not complete is moved aside before Snakemake looks
