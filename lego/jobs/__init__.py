"""Jobs with one key and one lock each: a trained and evaluated model (model_cache), the baselines of a dataset."""
