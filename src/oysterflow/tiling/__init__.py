"""Tiles: the grid and index, routing, the point store and the tile-points pass.

* :mod:`~oysterflow.tiling.grid`: outline -> tile, halos, digests, the index file;
* :mod:`~oysterflow.tiling.routing`: :class:`TileRouter`, points -> tiles by cell;
* :mod:`~oysterflow.tiling.store`: the point store, the cloud partitioned once
  into plan cells whatever the outlines, read by a tile's halo;
* :mod:`~oysterflow.tiling.points`: a tile's points from the store, a ``.xyz``
  file or the cloud;
* :mod:`~oysterflow.tiling.streaming` and :mod:`~oysterflow.tiling.xyz`: the
  outline-dependent ``tile-points`` pass and its files.
"""

from oysterflow.tiling.grid import (
                                    AUTO_STEP,
                                    BYTES_PER_POINT,
                                    DEFAULT_MARGIN,
                                    DEFAULT_TILE_SIZE,
                                    SNAP,
                                    TILE_MEMORY,
                                    auto_tile_size,
                                    halo_bounds,
                                    index_of_file,
                                    largest_outline,
                                    points_density,
                                    read_index,
                                    tile_id,
                                    tile_index,
                                    tile_row,
                                    write_index,
)
from oysterflow.tiling.points import cloud_density, load_tile_points
from oysterflow.tiling.routing import MAX_ROUTING_CELLS, TileRouter, router_of
from oysterflow.tiling.streaming import available_cpus, write_tile_points
from oysterflow.tiling.xyz import count_points, read_points, write_points

__all__ = ["AUTO_STEP", "BYTES_PER_POINT", "DEFAULT_MARGIN", "DEFAULT_TILE_SIZE",
           "MAX_ROUTING_CELLS", "SNAP", "TILE_MEMORY", "TileRouter", "auto_tile_size",
           "available_cpus", "cloud_density", "count_points", "halo_bounds", "index_of_file",
           "largest_outline", "load_tile_points", "points_density", "read_index", "read_points",
           "router_of", "tile_id", "tile_index", "tile_row", "write_index", "write_points",
           "write_tile_points"]
