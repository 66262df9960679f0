"""The object library: object sets on disk, their objects, and the tools that make them.

>>> from nonprehensile_gym.objects import load_object_set
>>> objects = load_object_set("procedural44")
>>> objects.names(split="unseen_category")
['lunch_bag_00', 'lunch_bag_01', 'marker_00', 'tape_00', 'lens_00']
>>> mug = objects["mug_00"]
>>> mug.stable_poses[0].height, len(mug.collision_paths)  # doctest: +SKIP

Generating (``generate``) and importing (``import``) sets: ``python -m nonprehensile_gym.objects -h``.
"""

from nonprehensile_gym.objects.library import (
    DEFAULT_SET,
    FORMAT_VERSION,
    MassProperties,
    ObjectAsset,
    ObjectSet,
    StablePose,
    available_sets,
    load_object_set,
    search_path,
    user_data_dir,
)

__all__ = [
    "DEFAULT_SET",
    "FORMAT_VERSION",
    "MassProperties",
    "ObjectAsset",
    "ObjectSet",
    "StablePose",
    "available_sets",
    "load_object_set",
    "search_path",
    "user_data_dir",
]
