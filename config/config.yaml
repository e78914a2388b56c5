# The experiment file of the main job: what `make tables`, `python -m lego sweep` and `snakemake --cores 2` run.
# Validated against workflow/schemas/config.schema.yaml (by the workflow, workflow/rules/common.smk, and by
# `lego sweep` alike: a mistake is one line); the schema says what every key means. `lego sweep` options write
# onto these values (`--seeds 3` sets `seeds: 3`); `snakemake --config seeds=3` does the same for a Snakemake user.
#
# A new ablation is one entry under `ablations:` (docs/add-an-ablation.md): the notebook that reports one run, the
# config field it sweeps and its values, the paper table it sits beside, and which generic extras it measures.

# ---------------------------------------------------------------------------------------------------- the sweep
preset: small                # config preset of every run: tiny | small | paper-m (GPU) | ...
data: data/synthetic-small   # dataset root (3D-R2N2 layout); a synthetic-tiny/-small folder is made if missing
confirmation: auto           # the confirmation test set (evaluation only): auto = DATA-confirm for synthetic data, "" = none
results: ""                  # run folders and tables; "" = results/ for small on data/synthetic-small, else results/<preset>-<dataset>
models: runs/models          # trained-model folders, one per unique training
stems: runs/stems            # pretrained CNN stems, one per dataset and stem config
seeds: 1                     # seeds 0..seeds-1 of every setting
only: []                     # ablations to run; [] = every enabled one
eval_views: "1,2,3,4,5,8,12,16,20"  # evaluation view counts (the paper's)
max_steps: -1                # -1 = each preset's own training length; a positive count bounds every training
tutorials: ""                # folder of the tutorials' executed copies; "" = none (make tables: results/tutorials)

# ------------------------------------------------------------------------------------------------ the ablations
# Every arm trains the shared ablation setup (LegoFormer-M, 12 queries, 4 training views: lego.base.config.
# ABLATION_BASE) with `overrides`, then its own value of `field` (or its arm's overrides).
ablations:
  query_count:
    title: Number of queries (decomposition factors)
    notebook: notebooks/ablations/query_count.ipynb
    param: N_QUERIES
    field: n_queries
    values: [2, 3, 4, 6, 8, 12, 16]
    setting: "q{value}"
    label: "{value} queries"
    paper: {table: view_count_vs_query_count, model: LegoFormer-M, setting: "n_queries={value}"}
    reference: 12
    layout: views_as_rows
    figure: grid

  train_views:
    title: Training view count
    notebook: notebooks/ablations/train_views.ipynb
    param: TRAIN_VIEWS
    field: train_views
    arms:
      - {value: 2, setting: tv2, label: trained on 2}
      - {value: 4, setting: tv4, label: trained on 4}
      - {value: 8, setting: tv8, label: trained on 8}
      - {value: 0, setting: tv1-10, label: "trained on [1, 10)"}  # 0 = a count drawn from [1, 10) per batch
    paper: {table: training_view_counts, model: LegoFormer-M, setting: "train_views={value}"}
    reference: 4
    compare_views: [1, 4, 20]
    row_header: training views

  weight_sharing:
    title: ALBERT-style weight sharing
    notebook: notebooks/ablations/weight_sharing.ipynb
    param: SHARE_LAYERS
    field: share_layers
    # The paper shares all 8 encoder and all 8 decoder layers of -M (168M -> 30.6M parameters); at the shared setup's
    # 2 + 1 layers sharing would merge two encoder layers and leave the decoder alone, so both arms have 4 + 4 layers.
    overrides: {n_enc_layers: 4, n_dec_layers: 4}
    arms:
      - {value: false, setting: vanilla, label: vanilla, paper_setting: share_layers=false}
      - {value: true, setting: shared, label: parameter sharing, paper_setting: share_layers=true}
    paper: {table: weight_sharing, model: LegoFormer-M}
    reference: false
    layout: views_as_rows
    extras: [parameter_counts, difference]

  decoding_schemes:
    title: Decoding schemes
    notebook: notebooks/ablations/decoding_schemes.ipynb
    param: SCHEME
    field: scheme
    arms:
      - {value: naive, label: Naive}
      - {value: naive_nar, label: Naive-nAR}
      - {value: naive_full, label: Naive-Full}
      - {value: lego, label: LegoFormer-M}
    paper: {table: comparison_decoding_schemes, model: LegoFormer-M, setting: "scheme={value}"}
    reference: lego
    layout: views_as_rows
    extras: [inference_cost]

  main_results:
    title: "Main results: LegoFormer-M and -S"
    notebook: notebooks/ablations/main_results.ipynb
    param: VARIANT
    arms:
      - {value: m, label: LegoFormer-M, paper_model: LegoFormer-M, overrides: {train_views: 8}}  # §4.1: 8 views
      - {value: s, label: LegoFormer-S, paper_model: LegoFormer-S,  # the -S preset's own setup: one view
         overrides: {variant: s, train_views: 1, val_views: 1}}
    paper: {table: multi_view_comparison, setting: ""}
    reference: m
    compare_views: [1]
    row_header: model
    extras: [per_category]

  # The supplementary table at the paper's 4³ patches (512 per object; ours elsewhere use 8³): opt-in, because a 4³
  # training step costs 7-8x an 8³ one (docs/results.md), about 40 minutes per arm and seed on one core of `small`.
  # `lego sweep --only decoding_patches` (or `snakemake --config only=decoding_patches`) runs it; its table sits beside
  # the decoding schemes' in results/decoding_patches.md.
  decoding_patches:
    title: "Decoding schemes at the paper's 4³ patches"
    notebook: notebooks/ablations/decoding_schemes.ipynb
    enabled: false
    param: SCHEME
    field: scheme
    overrides: {vox_patch: 4}
    arms:
      - {value: naive, setting: naive-p4, label: Naive (4³ patches)}
      - {value: naive_nar, setting: naive_nar-p4, label: Naive-nAR (4³ patches)}
    paper: {table: comparison_decoding_schemes, model: LegoFormer-M, setting: "scheme={value}"}
    layout: views_as_rows
    extras: [inference_cost]
