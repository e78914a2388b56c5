# The tutorials, each executed at its defaults into TUTORIALS/<name>.ipynb and .html. Its inputs are what it loads
# (its notebook, weights/, the dataset): mtimes do not decide (a fresh clone checks weights/ out after results/),
# the digest of their contents recorded in the executed copy does (lego.experiments.outputs).


rule tutorial:
    input:
        unpack(lambda w: {k: ancient(v) for k, v in G.tutorial_inputs(w).items()}),
    output:
        notebook=f"{TUTORIALS}/{{name}}.ipynb",
        html=f"{TUTORIALS}/{{name}}.html",
    params:
        out=lambda w, output: os.path.dirname(output.notebook),
    threads: graph.TRAIN_THREADS
    resources:
        mem_mb=4000,
        runtime=60,
    log:
        f"{LOGS}/tutorial-{{name}}.log",
    benchmark:
        f"{BENCH}/tutorial-{{name}}.tsv"
    shell:
        "{LEGO} job tutorial {wildcards.name:q} --out {params.out:q} > {log:q} 2>&1"
