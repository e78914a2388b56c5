# The schema of config/config.yaml: the one declaration of the sweep's settings and of an ablation entry.
# Snakemake validates the config with it (workflow/rules/common.smk); `python -m lego sweep` validates with it too and
# builds its command-line options from the settings' properties (lego/experiments/experiment_file.py).
$schema: "https://json-schema.org/draft/2020-12/schema"
description: the main job's experiment file
type: object
additionalProperties: false
properties:
  preset:
    type: string
    description: config preset of every run (tiny, small, paper-m, ...)
    default: small
  data:
    type: string
    description: dataset root in the 3D-R2N2 layout (a synthetic-tiny or synthetic-small folder is made if missing)
    default: data/synthetic-small
  results:
    type: string
    description: >-
      where run folders and tables go; "" = results/ for small on data/synthetic-small, else
      results/<preset>-<dataset folder>
    default: ""
  models:
    type: string
    description: trained-model folders
    default: runs/models
  stems:
    type: string
    description: pretrained-stem folders
    default: runs/stems
  seeds:
    type: integer
    minimum: 1
    description: seeds 0..N-1 of every setting
    default: 1
  only:
    type: [array, string]
    items: {type: string}
    description: ablations to run, a list or comma-separated (default every enabled one)
    default: []
  eval_views:
    type: string
    pattern: "^[0-9]+(,[0-9]+)*$"
    description: evaluation view counts, comma-separated
    default: "1,2,3,4,5,8,12,16,20"
  max_steps:
    type: integer
    minimum: -1
    maximum: 10000000  # lego.base.config.MAX_STEPS
    not: {const: 0}
    description: bound every training to N steps (-1 = the preset's max_steps)
    default: -1
  confirmation:
    type: string
    description: 'the confirmation test set every model is also scored on, evaluation only ("auto" = DATA-confirm for a synthetic dataset, made by `data synth --confirmation`, else none; "" = none)'
    default: auto
  tutorials:
    type: string
    description: also execute the tutorials at their defaults into this folder ("" = none)
    default: ""
  set:
    type: object
    description: >-
      config fields (lego.base.config.LegoConfig) set on every run of the sweep, over the preset and under each
      entry's own overrides (not the five the ablations vary); `--set key=value` on the command line. On a paper
      preset the sweep sets pretrained_backbone true (the paper's ImageNet VGG16); `set: {pretrained_backbone: false}`
      asks for a random frozen one
    default: {}
  ablations:
    type: object
    description: one entry per ablation (docs/add-an-ablation.md)
    additionalProperties: {$ref: "#/$defs/ablation"}
required: [ablations]

$defs:
  value:
    description: a grid value (the notebook parameter's value)
    type: [integer, number, boolean, string]
  overrides:
    type: object
    description: config fields (lego.base.config.LegoConfig) set on top of the shared ablation setup
  arm:
    type: object
    additionalProperties: false
    required: [value]
    properties:
      value: {$ref: "#/$defs/value"}
      setting: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$", description: "slug of its run folders (default from the ablation's `setting`)"}
      label: {type: string, description: "its series name in tables and figures (default from the ablation's `label`)"}
      overrides: {$ref: "#/$defs/overrides"}
      paper_model: {type: string, description: "its model in the paper table (default the ablation's paper.model)"}
      paper_setting: {type: string, description: "its setting in the paper table (default from paper.setting)"}
  ablation:
    type: object
    additionalProperties: false
    required: [title, notebook, param]
    oneOf:
      - required: [values]
      - required: [arms]
      - required: [grid]
    properties:
      title: {type: string}
      notebook: {type: string, pattern: "\\.ipynb$", description: "the notebook that reports one run (papermill)"}
      enabled: {type: boolean, default: true, description: "false: run only when named in `only`"}
      param: {type: string, pattern: "^[A-Z][A-Z0-9_]*$", description: "the notebook parameter the grid varies"}
      field: {type: string, description: "the config field that parameter sets (none: each arm's overrides)"}
      values: {type: array, minItems: 1, items: {$ref: "#/$defs/value"}}
      arms: {type: array, minItems: 1, items: {$ref: "#/$defs/arm"}}
      grid:
        type: object
        minProperties: 2
        additionalProperties: {type: array, minItems: 1, items: {$ref: "#/$defs/value"}}
        description: >-
          two or more config fields crossed, {field: [values]}: one arm per combination, its value the values
          joined by "-" (e.g. lego-6), its label "field=value, field=value", its run folders named by `setting`
          (a format of the fields, default the value)
      eval_views:
        type: string
        pattern: "^[0-9]+(,[0-9]+)*$"
        description: this ablation's own evaluation view counts, comma-separated (default the sweep's eval_views)
      overrides: {$ref: "#/$defs/overrides"}
      setting: {type: string, default: "{value}", description: "run-folder slug of a value, a format of {value}"}
      label: {type: string, default: "{value}", description: "series name of a value, a format of {value}"}
      paper:
        type: object
        additionalProperties: false
        description: the paper table beside which the collector shows this ablation (none for an ablation of your own)
        default: {}
        properties:
          table: {type: string, default: "", description: "lego/experiments/paper_tables/<table>.csv"}
          model: {type: string, default: LegoFormer-M}
          setting: {type: string, default: "", description: "the paper series of a value, a format of {value}"}
      reference: {$ref: "#/$defs/value"}
      compare_views: {type: array, items: {type: integer, minimum: 1}, default: [1, 4]}
      seeds:
        type: integer
        minimum: 1
        description: "this ablation's own seed count (seeds 0..N-1 of every arm), whatever the sweep's `seeds`: more seeds where fewer leave its verdicts undecided"
      layout: {enum: [views_as_rows, views_as_columns], default: views_as_columns}
      row_header: {type: string, description: "first column's name (views_as_columns; default the entry's field)"}
      figure: {enum: [views, grid], default: views, description: "metrics against views, or against the grid value"}
      extras:
        type: array
        items: {enum: [parameter_counts, difference, inference_cost, per_category]}
        default: []
        description: generic extra measures/tables/figures (lego/experiments/extras.py)
