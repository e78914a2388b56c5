"""The 13 ShapeNet categories of the 3D-R2N2 subset and the on-disk layout of its archives."""

# taxonomy id -> name, in the order of Pix2Vox's ShapeNet.json
CATEGORIES = {
    "02691156": "airplane",
    "02828884": "bench",
    "02933112": "cabinet",
    "02958343": "car",
    "03001627": "chair",
    "03211117": "display",
    "03636649": "lamp",
    "03691459": "speaker",
    "04090263": "rifle",
    "04256520": "sofa",
    "04379243": "table",
    "04401088": "telephone",
    "04530566": "watercraft",
}
NAME_TO_ID = {name: tid for tid, name in CATEGORIES.items()}

N_RENDERINGS = 24  # views per object
RENDERING_SIZE = 137  # pixels, RGBA
N_VOX = 32

# Path templates as in Pix2Vox/LegoFormer configs: (taxonomy_id, model_id[, view index])
RENDERING_TEMPLATE = "ShapeNetRendering/{taxonomy_id}/{model_id}/rendering/{view:02d}.png"
METADATA_TEMPLATE = "ShapeNetRendering/{taxonomy_id}/{model_id}/rendering/rendering_metadata.txt"
RENDERINGS_LIST_TEMPLATE = "ShapeNetRendering/{taxonomy_id}/{model_id}/rendering/renderings.txt"
VOXEL_TEMPLATE = "ShapeNetVox32/{taxonomy_id}/{model_id}/model.binvox"
TAXONOMY_FILE = "ShapeNet.json"  # Pix2Vox-style: [{taxonomy_id, taxonomy_name, baseline, train, val, test}]
STAMP_FILE = "lego_synth.json"  # a synthetic dataset's generation parameters, beside TAXONOMY_FILE (lego.data.synth)
