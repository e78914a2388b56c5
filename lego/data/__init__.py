"""Datasets in the 3D-R2N2 layout: readers, the paper's image pipeline, loaders, checks.

Light on import: names load their module (and torch) on first use.

    ShapeNetDataset, eval_dataset / test_dataset, list_objects                   lego.data.shapenet
    read_rendering, read_taxonomy, the layout checks                            lego.data.layout
    make_loader, ViewCountBatchSampler, BatchSpec                                lego.data.datamodule
    (the LightningDataModule is lego.engine.datamodules.LegoDataModule: lego.data never imports Lightning)
    Pix3DDataset                                                                 lego.data.pix3d
    train_pipeline, eval_pipeline, cache_side                                    lego.data.transforms
    read_binvox, write_binvox                                                    lego.data.binvox
"""

from importlib import import_module

_EXPORTS = {
    "ShapeNetDataset": "shapenet", "eval_dataset": "shapenet", "test_dataset": "shapenet",
    "list_objects": "shapenet", "read_rendering": "layout", "read_taxonomy": "layout",
    "make_loader": "datamodule", "ViewCountBatchSampler": "datamodule",
    "BatchSpec": "datamodule",
    "Pix3DDataset": "pix3d",
    "train_pipeline": "transforms", "eval_pipeline": "transforms", "cache_side": "transforms",
    "read_binvox": "binvox", "write_binvox": "binvox",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f"lego.data.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lego.data' has no attribute {name!r}")
