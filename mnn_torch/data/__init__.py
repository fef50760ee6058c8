"""The datasets of paper section 4 (E1): regions, paths, the build and the files.

    regions.py  Sector, OutsideBand, Box: the regions the sets span; the home posture
    paths.py    the ordered target paths (planar raster / random, spatial random walks)
    store.py    Dataset, train.npz / test.npz, the cache folder
    build.py    build_split / build_datasets: the constrained IK of every point

Only the light modules are re-exported here: the build (:mod:`mnn_torch.data.build`,
which runs the solver over whole datasets) is imported where a dataset is built.
"""

from .paths import box_paths, random_paths, raster_path
from .regions import Box, OutsideBand, Sector, default_home, home_posture
from .store import FORMAT_VERSION, Dataset, DatasetError, default_cache_dir, load_dataset, save_dataset

__all__ = ["FORMAT_VERSION", "DatasetError", "Dataset", "Sector", "OutsideBand", "Box", "default_home", "home_posture",
           "box_paths", "raster_path", "random_paths", "load_dataset", "save_dataset", "default_cache_dir"]
