"""lego.experiments.recipe: the recipe table and the architecture's shapes come from the configs (and the models
they build), so they follow a config change; the public code's and the paper's values are kept once."""

from __future__ import annotations

import dataclasses

import matplotlib

matplotlib.use("Agg")

from lego.base.presets import resolve
from lego.experiments import recipe


def test_recipe_rows_read_the_configs():
    table = recipe.recipe_table(("small", "paper-m"))
    assert list(table.index) == list(recipe.ITEMS)
    assert list(table.columns) == ["small", "paper-m", "public code", "paper"]
    small, paper_m = resolve("small"), resolve("paper-m")
    assert table.loc["optimiser", "small"] == "AdamW" and table.loc["optimiser", "paper-m"] == "Adagrad"
    assert table.loc["batch size", "small"] == str(small.batch_size)
    assert table.loc["training steps", "paper-m"] == f"{paper_m.max_steps:,}"
    assert table.loc["encoder + decoder layers", "small"] == f"{small.n_enc_layers} + {small.n_dec_layers}"
    assert table.loc["-M MaxPool kernel", "paper-m"].startswith("3 ")  # read from the model paper-m builds
    assert table.loc["-M MaxPool kernel", "paper"].startswith("2 ")  # the paper's text; ours and the public code: 3
    assert table.loc["-M MaxPool kernel", "public code"].startswith("3 ")
    # a config change shows up in the row
    changed = recipe.recipe(dataclasses.replace(small, optimizer="adagrad", ema_decay=0.0, max_steps=123))
    assert changed["optimiser"] == "Adagrad" and changed["weight averaging"] == "none"
    assert changed["training steps"] == "123"
    assert set(recipe.PUBLIC) == set(recipe.PAPER) == set(recipe.ITEMS)


def test_architecture_shapes_follow_the_config():
    small = recipe.architecture_stages(resolve("small"), batch=2, views=4)
    assert [s.box for s in small] == ["images", "stem", "neck", "tokens", "encoder", "decoder", "factors z, y, x",
                                      "grid"]
    shapes = {s.box: s.shape for s in small}
    cfg = resolve("small")
    assert shapes["images"] == (2, 4, 3, cfg.image_size, cfg.image_size)
    assert shapes["tokens"] == (2, 4, 1, cfg.d_model)
    assert shapes["decoder"] == (2, cfg.n_queries, cfg.d_model)
    assert shapes["factors z, y, x"] == (2, cfg.n_queries, 32) and shapes["grid"] == (2, 32, 32, 32)
    paper = {s.box: s.shape for s in recipe.architecture_stages(resolve("paper-m"), batch=1, views=8)}
    assert paper["stem"] == (1, 8, 512, 28, 28) and paper["neck"] == (8, 64, 8, 8)  # 28 -> 26 -> 24 -pool 3-> 8
    wide = {s.box: s.shape for s in recipe.architecture_stages(resolve("small", {"d_model": 64, "n_queries": 6}))}
    assert wide["decoder"][1:] == (6, 64)
    s = {st.box: st.shape for st in recipe.architecture_stages(resolve("small-s"), batch=1)}
    assert s["tokens"][2] == (cfg.feature_side // cfg.s_patch) ** 2  # -S: patch tokens


def test_architecture_figure_draws_every_preset():
    from lego import viz

    fig = viz.plot_architecture(("small", "paper-m"))
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "(b, v, 3, 224, 224)" in texts and "(b, v, 3, 48, 48)" in texts and "(b, q, 768)" in texts
    assert "learned\nqueries (q)" in texts and "memory (cross-attention)" in texts  # what enters the decoder
    matplotlib.pyplot.close(fig)
