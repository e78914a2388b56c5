"""Seeing the blocks: meshcat scenes, static HTML export, and matplotlib figures.

    meshes   voxel grids -> exposed-face or marching-cubes meshes, the part palette
    parts    per-part volumes, first-k aggregates, part labels (from the model's factors)
    scene    meshcat scenes (ground truth | prediction, parts, aggregation) and their offline HTML
    server   the kernel's loopback-only meshcat server (`get_visualizer`)
    architecture  matplotlib: the stages of the forward pass with their tensor shapes, per preset
    figures  matplotlib: views, voxel renders, parts, aggregation strip, attention maps, training curves
    widgets  notebook display and the ipywidgets slider over k
"""

from lego.viz.architecture import plot_architecture
from lego.viz.figures import (
                              denormalize,
                              part_summary,
                              plot_aggregation,
                              plot_gallery,
                              plot_parts,
                              plot_patch_attention,
                              plot_query_attention,
                              plot_reconstruction,
                              plot_training,
                              plot_view_attention,
                              plot_views,
                              plot_voxels,
                              save_figure,
                              world_bounds,
)
from lego.viz.meshes import (
                              GRID_AXES,
                              GT_COLOR,
                              PALETTE,
                              PRED_COLOR,
                              QuadMesh,
                              part_color,
                              smooth_mesh,
                              to_world,
                              voxel_faces,
)
from lego.viz.parts import aggregate, chair_boxes, factors_from_boxes, n_parts, part_grids, part_labels, part_values
from lego.viz.scene import (
                              RecordingWindow,
                              aggregation_scene,
                              draw_voxels,
                              frame_camera,
                              offline_scene,
                              reconstruction_scene,
                              save_aggregation_html,
                              save_scene_html,
                              scene_html,
                              voxel_scene,
)
from lego.viz.server import get_visualizer, server_process, shutdown_visualizer
from lego.viz.widgets import aggregation_slider, show

__all__ = [
    "GRID_AXES", "GT_COLOR", "PALETTE", "PRED_COLOR", "QuadMesh", "RecordingWindow", "aggregate", "aggregation_scene",
    "aggregation_slider", "chair_boxes", "denormalize", "draw_voxels", "factors_from_boxes", "frame_camera",
    "get_visualizer", "n_parts", "offline_scene", "part_color", "part_grids", "part_labels", "part_summary",
    "part_values", "plot_aggregation", "plot_architecture", "plot_gallery", "plot_parts", "plot_patch_attention",
    "plot_query_attention",
    "plot_reconstruction", "plot_training", "plot_view_attention", "plot_views", "plot_voxels",
    "reconstruction_scene", "save_aggregation_html", "save_figure", "save_scene_html", "scene_html",
    "server_process", "show", "shutdown_visualizer", "smooth_mesh", "to_world", "voxel_faces", "voxel_scene",
    "world_bounds",
]
