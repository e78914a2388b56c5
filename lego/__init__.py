"""lego: LegoFormer (Yagubbayli et al.), reproduced and taught in notebooks.

The package is built in layers; a module imports only its own layer and those below it
(tests/test_house.py checks this and that the import graph has no circle):

    base          errors, paths, atomic writes, view counts, config (the facts)
    compute       model/, data/, compute/ (loss, metrics, scoring, meshes, fingerprints)
    engine        training with Lightning, the pretrained stem, evaluation, the public protocol, checkpoints
    jobs          a trained and evaluated model, the baselines: one key and one lock each
    experiments   ablation records, the plan, the workflow's jobs, tables, discussion, run record; viz/
    commands      `python -m lego ...`, the Snakemake front (workflow/Snakefile runs the jobs)
"""

__version__ = "0.1.0"
