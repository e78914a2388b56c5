"""The pure-torch model: no Lightning here, so it can be read and reused alone."""

from lego.model.legoformer import LegoFormer, build_model, count_parameters
from lego.model.schemes import compose_volume, part_volumes

__all__ = ["LegoFormer", "build_model", "count_parameters", "compose_volume", "part_volumes"]
