# Read by every `snakemake` run of workflow/Snakefile (Snakemake's default workflow profile) and so by `lego sweep`.
# Outputs are named by keys (lego.experiments.plan) and checked by content (lego.experiments.outputs); Snakemake's
# code and software-env triggers would re-run every trained model after an edit of a rule's shell line or a package
# upgrade, which changes nothing a job computes.
rerun-triggers: [mtime, params, input]
rerun-incomplete: true
