"""The 13 parametric shape generators of the synthetic dataset, one per R2N2 category.

Each generator takes a random stream and a palette and returns a list of convex parts
(`lego.data.render.Part`) in ShapeNet's canonical frame; `lego.data.synth` voxelises, renders and
writes them. Changing a generator changes the data: bump `lego.data.synth.FORMAT_VERSION`.
"""

from lego.data.shapes.common import Palette
from lego.data.shapes.furniture import gen_bench, gen_cabinet, gen_chair, gen_sofa, gen_table
from lego.data.shapes.objects import (
                                      gen_airplane,
                                      gen_car,
                                      gen_display,
                                      gen_lamp,
                                      gen_rifle,
                                      gen_speaker,
                                      gen_telephone,
                                      gen_watercraft,
)

__all__ = ["GENERATORS", "Palette"]

GENERATORS = {
    "airplane": gen_airplane, "bench": gen_bench, "cabinet": gen_cabinet, "car": gen_car,
    "chair": gen_chair, "display": gen_display, "lamp": gen_lamp, "speaker": gen_speaker,
    "rifle": gen_rifle, "sofa": gen_sofa, "table": gen_table, "telephone": gen_telephone,
    "watercraft": gen_watercraft,
}
