"""What the workflow's rules (workflow/rules/*.smk) ask of the plan: outputs by path, each job's inputs, resources and
priority. Nothing here imports torch, so Snakemake parses the graph in well under a second.

Paths are the settings' strings joined (relative to the repository root, where Snakemake runs), never made
absolute, so a target given as `results/query_count/q12-seed0/metrics.json` is the same file as the rule's output.
Every input is `ancient` in the rules: an output that is present is done (Snakemake does not remake a missing
intermediate for a present output, so the committed results need no models), and `lego.experiments.outputs` makes
"present" mean "complete and of this plan" by moving aside, before Snakemake looks, whatever is not.
"""

from __future__ import annotations

import os
import shlex
import sys
from base64 import urlsafe_b64encode
from pathlib import Path
from typing import Any

from lego.base.errors import DataError
from lego.base.paths import project_path, project_root
from lego.compute.fingerprint import data_fingerprint
from lego.data.synth import FORMAT_VERSION
from lego.data.taxonomy import STAMP_FILE, TAXONOMY_FILE
from lego.experiments import experiment_file, outputs
from lego.experiments.ablations import ABLATIONS, notebook_path
from lego.experiments.plan import (  # noqa: F401 (rules read them)
    FIRST,
    STEM_THREADS,
    TRAIN_THREADS,
    Plan,
    Settings,
    check_confirmation,
    confirmation_size,
    default_results,
    synthetic_seed,
    synthetic_size,
    tutorial_notebooks,
)
from lego.experiments.tutorial import tutorial_weight_files

WEIGHTS_DIR = Path("weights")  # what the tutorials load besides their notebook and the data
DEFAULT_RESOURCES = {"threads": TRAIN_THREADS, "gpu": 0, "mem_mb": 3_000, "runtime": 120, "priority": 0}


def _join(*parts: str) -> str:
    return os.path.join(*parts)


class Graph:
    """The plan of one workflow invocation, built once the dataset exists (before that its keys cannot be known)."""

    def __init__(self, config: dict[str, Any], *, checkpoints=None, workflow=None):
        config = experiment_file.validate(config, "the workflow's config")
        own = next((f for f in reversed(list(getattr(workflow, "overwrite_configfiles", None) or []))
                    if experiment_file.users_file(f) is not None), None)  # `snakemake --configfile mine.yaml`
        if own is not None and not config["results"]:  # a user's experiment never writes into the committed results/
            config["results"] = experiment_file.own_results(own, config["preset"], config["data"])
        self.settings = Settings.from_config(config)
        self.config = self.settings.to_config()
        self.checkpoints = checkpoints
        self.workflow = workflow  # Snakemake's; None outside Snakemake (tests, `lego sweep --dry-run`)
        self.lego_command = f"{shlex.quote(sys.executable)} -m lego"
        self.experiment_file = experiment_file.effective_file(self.config, self.settings)
        self._plan: Plan | None = None
        self._checked = False
        self._incomplete: list[tuple[Path, str]] | None = None

    # ---------------------------------------------------------------------------------------- the data
    @property
    def synthetic_size(self) -> str | None:
        return synthetic_size(self.settings.data)

    @property
    def synthetic_seed(self) -> int:
        """The dataset seed it is made with: N for synthetic-SIZE-drawN, else the development data's."""
        return synthetic_seed(self.settings.data)

    @property
    def data_marker_path(self) -> str:
        """The file whose presence says the dataset is there: a synthetic dataset's stamp, else its split file."""
        return _join(self.settings.data, STAMP_FILE if self.synthetic_size else TAXONOMY_FILE)

    def data_input(self, wildcards=None) -> str:
        return self.data_marker_path

    def data_exists(self) -> bool:
        return project_path(self.data_marker_path).is_file()

    # ------------------------------------------------------------------------------- the confirmation test set
    @property
    def confirmation_data(self) -> str | None:
        return self.settings.confirmation_data

    @property
    def confirmation_size(self) -> str | None:
        return confirmation_size(self.confirmation_data)

    def confirmation_fingerprint(self) -> str | None:
        """The confirmation set's fingerprint; "" while it is not made yet (no scoring on disk can be of it); None
        when the plan has none."""
        if not self.confirmation_data:
            return None
        if not project_path(self.confirmation_marker_path).is_file():
            return ""
        return data_fingerprint(self.confirmation_data)

    @property
    def confirmation_marker_path(self) -> str:
        return _join(self.confirmation_data, STAMP_FILE if self.confirmation_size else TAXONOMY_FILE)

    @property
    def ablation_names(self) -> list[str]:
        return list(ABLATIONS)

    # ---------------------------------------------------------------------------------------- the plan
    def plan(self) -> Plan:
        """The plan; a synthetic dataset that is not there yet is made first (the `dataset` checkpoint)."""
        if self._plan is None:
            if not self.data_exists():
                if self.synthetic_size and self.checkpoints is not None:
                    self.checkpoints.dataset.get()  # Snakemake makes it, then asks again
                raise DataError(f"{self.settings.data}: no dataset there (expected a dataset in the 3D-R2N2 layout)")
            self._plan = Plan.build(self.settings)
            self.check_outputs()
        return self._plan

    def incomplete(self) -> list[tuple[Path, str]]:
        """[(path, why)] of every output of the plan that is present but not complete (`lego.experiments.outputs`),
        worked out once; the one decision of "done" beside Snakemake's own "present"."""
        if self._incomplete is None:
            tutorials = self.tutorial_digests() if self.settings.tutorials else {}  # only where this run makes them
            self._incomplete = outputs.incomplete_outputs(
                self.plan(), self.notebook_digests(), tutorials, project_path(self.tutorials_dir),
                project_path(self.baselines_output()), self.confirmation_fingerprint())
        return self._incomplete

    def check_outputs(self) -> list[tuple[Path, str]]:
        """Move aside every output of the plan that is present but not complete (a real run, main process only);
        a dry run lists them (and `lego sweep --dry-run` hands them to Snakemake as --forcerun, `forced_targets`,
        so that its plan is the real one). A job's own process checks nothing. -> [(path, why)]."""
        if self._checked or self._plan is None:
            return []
        self._checked = True
        if self.workflow is not None and not self.workflow.is_main_process:
            return []
        found = self.incomplete()
        if self.executes():
            self.clear_stale_engine_marks({str(outputs.output_of(path)) for path, _ in found})
        later = self._not_needed_now() if found else set()
        for path, why in found:
            remade = ("it is made again when a run needs it (none does now)" if str(outputs.output_of(path)) in later
                      else "it is made again")
            if self.executes():
                where = outputs.move_aside(path)
                print(f"lego: {path} is not complete ({why}): moved to {where}; {remade}", file=sys.stderr)
            else:
                print(f"lego: {path} is not complete ({why}): a run moves it aside; {remade}", file=sys.stderr)
        return found

    def clear_stale_engine_marks(self, remade: set[str]) -> list[str]:
        """Snakemake's own "incomplete" marks on outputs our check found complete: removed, so that it does not run
        those jobs again. A stop that comes as a job has just written its output leaves that output marked; Snakemake
        9.27 then reruns that job alone (`--rerun-incomplete`, every input `ancient`) and ends with status 0 having
        made nothing downstream. Whether an output is done is decided here, by its content (a model's weights against
        their checksum, a report's files), once: an output that is not complete is moved aside instead.
        -> the outputs whose marks were removed."""
        cleared: list[str] = []
        if not (project_root() / ENGINE_INCOMPLETE).is_dir():
            return cleared
        for output in self.rule_outputs():
            mark = engine_incomplete_mark(output)
            if mark.is_file() and project_path(output).is_file() and str(project_path(output)) not in remade:
                mark.unlink(missing_ok=True)
                cleared.append(output)
                print(f"lego: {output} is complete (checked by its content); Snakemake's mark of it as incomplete, "
                      "left by a stop as its job ended, is removed", file=sys.stderr)
        return cleared

    def forced_targets(self) -> list[str]:
        """The rule outputs (as the rules name them) of what a real run would move aside and remake: what a dry run
        passes to Snakemake as `--forcerun`, so that Snakemake's plan of the dry run is the real run's. A model (or
        stem) moved aside is remade only where a run that needs it is made (a present report does not remake a
        missing model: the committed results need none), so only such a one is forced."""
        if not self.data_exists():
            return []
        self._checked = True  # listed by Snakemake's own parse of the dry run, not twice
        named = {project_path(o): o for o in self.rule_outputs()}
        later = self._not_needed_now()
        return [named[f] for path, _ in self.incomplete()
                if (f := outputs.output_of(path)) in named and str(project_path(named[f])) not in later]

    def _not_needed_now(self) -> set[str]:
        """The models' and stems' outputs (absolute) that no run made by this invocation needs: one of them that is
        moved aside is made again only when a run needs it."""
        p = self.plan()
        remade = {outputs.output_of(path) for path, _ in self.incomplete()}

        def missing(path: str) -> bool:
            return project_path(path) in remade or not project_path(path).is_file()

        needed = {r.model_key for r in p.runs if missing(self.run_path(r))
                  or (self.confirmation_data and missing(self.confirm_path(r)))}
        stems = {p.models[k].stem_key for k in needed if missing(self.model_path(k))}
        upstream = {self.model_path(k) for k in p.models if k not in needed}
        upstream |= {self.stem_path(k) for k in p.stems if k not in stems}
        return {str(project_path(u)) for u in upstream}

    def rule_outputs(self) -> list[str]:
        """Every output of the plan, as the rules name it."""
        p = self.plan()
        out = [self.run_path(r) for r in p.runs] + [self.confirm_path(r) for r in p.runs] + [self.tables_path()]
        out += [self.model_path(k) for k in p.models] + [self.stem_path(k) for k in p.stems]
        if self.settings.tutorials:  # only where this invocation makes them
            out += [_join(self.settings.tutorials, f"{n}.{ext}") for n in self.tutorial_names() for ext in ("ipynb", "html")]
        return out

    def executes(self) -> bool:
        """Whether this is Snakemake's main process about to run jobs (not a dry run, a --summary, a --rulegraph
        or a job's own process on a cluster node): only then are incomplete outputs moved aside. At parse time
        Snakemake has not chosen its executor yet, so its command line says (`informational_run`)."""
        w = self.workflow
        if w is None or not w.is_main_process:
            return False
        if w.executor_plugin is not None:
            return not w.dryrun
        return not informational_run(sys.argv[1:])

    def check_before_run(self) -> None:
        """Check the outputs now (the rules' files call this once parsed) when the dataset is there, so Snakemake
        sees what was moved aside from its first look at the files; else once the dataset is made."""
        check_confirmation(self.settings)
        if self.data_exists():
            self.plan()

    def notebook_digests(self) -> dict[str, str]:
        return notebook_digests()

    @property
    def tutorials_dir(self) -> str:
        return self.settings.tutorials or "results/tutorials"

    def tutorial_names(self) -> list[str]:
        return [p.stem for p in tutorial_notebooks()]

    def tutorial_digests(self) -> dict[str, str]:
        return {name: tutorial_digest(name) for name in self.tutorial_names()}

    # ---------------------------------------------------------------------------------------- outputs
    def run_path(self, run) -> str:
        return _join(self.settings.results, run.ablation, run.run_id, "metrics.json")

    def model_path(self, key: str) -> str:
        return _join(self.settings.models, key, "cache.json")

    def stem_path(self, key: str) -> str:
        return _join(self.settings.stems, key, "stem.json")

    def baselines_output(self, wildcards=None) -> str:
        """results/baselines/<dataset folder>.csv.gz: the baselines' per-object scores on the test split."""
        return _join(self.settings.results, "baselines", f"{Path(os.path.normpath(self.settings.data)).name}.csv.gz")

    def confirm_path(self, run) -> str:
        """<run folder>/confirmation/evaluation.json: the run's model scored on the confirmation set (written last)."""
        return _join(self.settings.results, run.ablation, run.run_id, outputs.CONFIRMATION_FOLDER,
                     outputs.CONFIRMATION_DONE)

    def tables_path(self) -> str:
        return _join(self.settings.results, "tables.md")

    def final_outputs(self) -> list[str]:
        out = [self.tables_path()]
        if self.settings.tutorials:
            self.plan()  # checks the executed copies too
            out += [_join(self.settings.tutorials, f"{n}.{ext}") for n in self.tutorial_names() for ext in ("ipynb", "html")]
        return out

    # ---------------------------------------------------------------------------------------- inputs
    def model_inputs(self, wildcards) -> list[str]:
        p = self.plan()
        m = p.model(wildcards.key)
        return [self.data_marker_path] + ([self.stem_path(m.stem_key)] if m.stem_key else [])

    def _run(self, wildcards):
        return self.plan().run(f"{wildcards.ablation}/{wildcards.setting}-seed{wildcards.seed}")

    def report_inputs(self, wildcards) -> dict[str, str]:
        """Its notebook, its model and the baselines (the rules mark every input `ancient`: what an output is made
        from is checked by content and key, `lego.experiments.outputs`, not by modification times)."""
        run = self._run(wildcards)
        return {"notebook": str(notebook_path(ABLATIONS[run.ablation])), "model": self.model_path(run.model_key),
                "baselines": self.baselines_output()}

    def confirm_inputs(self, wildcards) -> dict[str, str]:
        """The run's report (its metrics.json names the model), its model and the confirmation set."""
        run = self._run(wildcards)
        return {"run": self.run_path(run), "model": self.model_path(run.model_key),
                "data": self.confirmation_marker_path}

    def tables_inputs(self, wildcards) -> list[str]:
        runs = self.plan().runs
        confirm = [self.confirm_path(r) for r in runs] if self.confirmation_data else []
        return [self.run_path(r) for r in runs] + confirm + [self.baselines_output()]

    def tutorial_inputs(self, wildcards) -> dict[str, str]:
        """Its notebook and the data (weights/ enters the digest `outputs.tutorial_problem` checks)."""
        return {"notebook": str(Path("notebooks") / f"{wildcards.name}.ipynb"), "data": self.data_marker_path}

    # ---------------------------------------------------------------------------------------- resources
    def model_resources(self, key: str) -> dict[str, Any]:
        """A training's threads, memory, time limit and priority; defaults while the dataset is not there yet
        (a model asked for by its path from a fresh clone: its resources are known once the plan is)."""
        if self._plan is None and not self.data_exists():
            return DEFAULT_RESOURCES
        p = self.plan()
        return p.model(key).resources if key in p.models else DEFAULT_RESOURCES

    def report_priority(self, ablation: str, setting: str, seed: str) -> int:
        if self._plan is None and not self.data_exists():
            return 0
        run = self.plan().run(f"{ablation}/{setting}-seed{seed}")
        return self.model_resources(run.model_key)["priority"] + 1


ENGINE_INCOMPLETE = Path(".snakemake") / "incomplete"  # Snakemake's file persistence: one mark per output


def engine_incomplete_mark(output: str) -> Path:
    """Where Snakemake (9, file persistence) marks `output` (as the rule names it) incomplete: the URL-safe base64 of
    the name, cut into pieces a file name can hold, all but the last prefixed "@"."""
    folder = project_root() / ENGINE_INCOMPLETE
    b64 = urlsafe_b64encode(output.encode()).decode()
    try:
        room = os.pathconf(folder if folder.is_dir() else project_root(), "PC_NAME_MAX") or 255
    except OSError:
        room = 255
    pieces = [b64[i:i + room - 1] for i in range(0, len(b64), room - 1)]
    return folder.joinpath(*["@" + p for p in pieces[:-1]], pieces[-1])


INFORMATIONAL = {"--dry-run", "--dryrun", "--summary", "--detailed-summary", "--list-changes", "--lc", "--rulegraph",
                 "--dag", "--filegraph", "--d3dag", "--lint", "--list-rules", "--list-target-rules", "--lt", "--unlock",
                 "--cleanup-metadata", "--list-untracked", "--list-input-changes", "--li", "--list-params-changes", "--lp",
                 "--list-code-changes", "--lc", "--delete-all-output", "--delete-temp-output", "--print-compilation",
                 "--export-cwl", "--containerize", "--generate-unit-tests", "--version", "--help"}  # run no job
SHORT_INFORMATIONAL = set("nlSDhv")  # -n, -l, -S, -D, -h, -v (also inside a group such as -np)


def informational_run(argv: list[str]) -> bool:
    """Whether a Snakemake command line runs no job (a dry run, a summary, a drawing of the graph, a lint, ...)."""
    for a in argv:
        if a == "--":
            break
        if a.split("=", 1)[0] in INFORMATIONAL:
            return True
        if a.startswith("-") and not a.startswith("--") and a[1:].isalpha() and SHORT_INFORMATIONAL & set(a[1:]):
            return True
    return False


def notebook_digests() -> dict[str, str]:
    """{ablation: the digest of the notebook that reports its runs} (what a report's status.json records)."""
    return {name: outputs.file_digest([project_path(notebook_path(a))]) for name, a in ABLATIONS.items()}


def tutorial_digest(name: str) -> str:
    """The identity of what tutorial `name` loads: its notebook, the files of weights/ it reads (declared once,
    `lego.experiments.tutorial.TUTORIAL_WEIGHTS`), the synthetic data's format version (its data is made from that,
    deterministically)."""
    weights = tutorial_weight_files(name)
    return outputs.file_digest([project_root() / "notebooks" / f"{name}.ipynb", *weights]) + f"-data{FORMAT_VERSION}"


__all__ = ["Graph", "default_results", "tutorial_digest", "FIRST", "STEM_THREADS", "TRAIN_THREADS"]
