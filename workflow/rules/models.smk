# The dataset (a synthetic one is made here), the pretrained stems, the models and the baselines.


if G.synthetic_size:

    checkpoint dataset:
        output:
            G.data_marker_path,
        params:
            data=lambda w, output: os.path.dirname(output[0]),
            size=G.synthetic_size,
            seed=G.synthetic_seed,
        threads: workflow.cores
        resources:
            mem_mb=8000,
            runtime=60,
        log:
            f"{LOGS}/dataset.log",
        shell:
            "{LEGO} data synth --out {params.data:q} --preset {params.size} --seed {params.seed} > {log:q} 2>&1"


if G.confirmation_size:

    rule confirmation_dataset:
        output:
            G.confirmation_marker_path,
        params:
            data=lambda w, output: os.path.dirname(output[0]),
            size=G.confirmation_size,
        threads: workflow.cores
        resources:
            mem_mb=8000,
            runtime=30,
        log:
            f"{LOGS}/confirmation-dataset.log",
        shell:
            "{LEGO} data synth --confirmation --out {params.data:q} --preset {params.size} > {log:q} 2>&1"


rule stem:
    input:
        ancient(G.data_marker_path),
    output:
        f"{STEMS}/{{stem}}/stem.json",
    priority: graph.FIRST  # every training of its setup waits for it (else the trainings of other setups always win)
    threads: graph.STEM_THREADS
    resources:
        mem_mb=6000,
        runtime=120,
    log:
        f"{LOGS}/stem-{{stem}}.log",
    benchmark:
        f"{BENCH}/stem-{{stem}}.tsv"
    shell:
        "{LEGO} job stem {wildcards.stem:q} --experiment {EXPERIMENT:q} > {log:q} 2>&1"


rule model:
    input:
        lambda w: [ancient(p) for p in G.model_inputs(w)],
    output:
        f"{MODELS}/{{key}}/cache.json",
    threads: lambda w: G.model_resources(w.key)["threads"]
    priority: lambda w: G.model_resources(w.key)["priority"]  # seed by seed, the longest trainings first
    resources:
        mem_mb=lambda w: G.model_resources(w.key)["mem_mb"],
        runtime=lambda w: G.model_resources(w.key)["runtime"],
        gpu=lambda w: G.model_resources(w.key)["gpu"],
    log:
        f"{LOGS}/model-{{key}}.log",
    benchmark:
        f"{BENCH}/model-{{key}}.tsv"
    shell:
        "{LEGO} job model {wildcards.key:q} --experiment {EXPERIMENT:q} > {log:q} 2>&1"


rule baselines:
    input:
        ancient(G.data_marker_path),
    output:
        G.baselines_output(),  # the baselines' per-object scores (committed with the results); the job caches the rest
    priority: graph.FIRST  # every report waits for it
    threads: graph.TRAIN_THREADS
    resources:
        mem_mb=3000,
        runtime=60,
    log:
        f"{LOGS}/baselines.log",
    shell:
        "{LEGO} job baselines --experiment {EXPERIMENT:q} > {log:q} 2>&1"
