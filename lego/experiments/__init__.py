"""Experiments: the ablation records, the plan (run identity), the workflow's jobs (tasks), what a run measures, the tables, the discussion, the run record, the tutorials' helpers."""
