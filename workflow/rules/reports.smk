# One report per run (its ablation's notebook executed by papermill; it loads its model), its model scored on the
# confirmation test set (evaluation only), then the tables.


rule report:
    input:
        unpack(lambda w: {k: ancient(v) for k, v in G.report_inputs(w).items()}),
    output:
        f"{RESULTS}/{{ablation}}/{{setting}}-seed{{seed}}/metrics.json",
    params:
        run=lambda w: f"{w.ablation}/{w.setting}-seed{w.seed}",
    priority: lambda w: G.report_priority(w.ablation, w.setting, w.seed)  # just above its model's
    threads: graph.TRAIN_THREADS
    resources:
        mem_mb=3000,
        runtime=60,
    log:
        f"{LOGS}/report-{{ablation}}-{{setting}}-seed{{seed}}.log",
    benchmark:
        f"{BENCH}/report-{{ablation}}-{{setting}}-seed{{seed}}.tsv"
    shell:
        "{LEGO} job report {params.run:q} --experiment {EXPERIMENT:q} > {log:q} 2>&1"


rule confirm:
    input:
        unpack(lambda w: {k: ancient(v) for k, v in G.confirm_inputs(w).items()}),
    output:
        f"{RESULTS}/{{ablation}}/{{setting}}-seed{{seed}}/confirmation/evaluation.json",
    params:
        run=lambda w: f"{w.ablation}/{w.setting}-seed{w.seed}",
    priority: lambda w: G.report_priority(w.ablation, w.setting, w.seed)
    threads: graph.TRAIN_THREADS
    resources:
        mem_mb=3000,
        runtime=30,
    log:
        f"{LOGS}/confirm-{{ablation}}-{{setting}}-seed{{seed}}.log",
    benchmark:
        f"{BENCH}/confirm-{{ablation}}-{{setting}}-seed{{seed}}.tsv"
    shell:
        "{LEGO} job confirm {params.run:q} --experiment {EXPERIMENT:q} > {log:q} 2>&1"


rule tables:
    input:
        lambda w: [ancient(p) for p in G.tables_inputs(w)],
    output:
        f"{RESULTS}/tables.md",
    params:
        results=lambda w, output: os.path.dirname(output[0]),
        preset=S.preset,
        only=["--only", ",".join(S.only)] if S.only else [],  # a list: `:q` of "" is nothing, and --only took the next option
    resources:
        mem_mb=3000,
        runtime=30,
    log:
        f"{LOGS}/tables.log",
    shell:
        "{LEGO} collect --results {params.results:q} --preset {params.preset:q} {params.only:q} --experiment {EXPERIMENT:q} > {log:q} 2>&1"
