# oysterflow workflow configuration. Every key is described in config/README.md
# and checked against workflow/schemas/config.schema.yaml (a wrong key or type
# is an error naming the key). Paths are relative to the working directory.
#
# As shipped, it runs on a synthetic demo reef that the workflow generates
# itself (rule `demo`), so `snakemake --cores 2` works on a fresh clone. The demo's
# files are used only with the demo's outlines: give your own outlines and the
# demo is neither generated nor compared with. Keys whose value is null can be
# unset from the command line too: --config reference=null (or none, or empty).

outlines: demo/outlines.gpkg      # shell outlines (GeoPackage, Shapefile, GeoJSON, FlatGeobuf, GeoParquet)
layer: null                       # layer of the outline file (null: the first)
id_field: null                    # null: auto-detect shell_id, id or fid
points: demo/cloud.laz            # LAS/LAZ/COPC: a path, a glob ("scans/*.laz") or a list
points_crs: check                 # check | transform | ignore (cloud CRS vs outline CRS; none declared: the outlines')
reference: demo/reference.gpkg    # reference central lines, matched by id; null: no evaluation (the demo's: only with the demo's outlines)
results: results                  # final tables, figures and per-tile intermediates
tile_size: auto                   # m, or auto: from the cloud's density (docs/pointcloud.md, "Tile size")

store:                            # the point store, partitioned once (docs/pointcloud.md)
  cell_size: 0.5                  # m, side of its plan cells
  part_points: 20000000           # most points per partition job (larger files are split)
  threads: null                   # threads of one partition job (null: cores / parts)

demo:                             # the generated reef, used when outlines point into demo.dir
  dir: demo
  n_shells: 200
  seed: 0
  density: 10.0                   # points per cm² (Stetten: ~150)

centerline:                       # the 2D central line (paper, section 2.3); defaults are the paper's
  max_points: 100                 # outline points after resampling
  junction_share: 0.3             # junctions within 30% of the length from an end are inspected
  max_opening_angle: 155.0        # degrees; a sharper junction marks a corner branch
  prune_ratio: 1.0                # side branches shorter than this many inscribed radii are pruned

cleaning:
  method: surface                 # surface | poisson | outlier | none
  outlier_neighbors: 8
  outlier_std: 2.0
  poisson_depth: 8                # largest depth; the depth follows poisson_cell
  poisson_trim: 0.05
  poisson_max_shift: 0.005        # m
  poisson_cell: 0.005             # m, target size of the finest Poisson cells
  fit_radius: 0.007               # m, plan radius of the local surface fit at a node
  fit_degree: 2                   # 1 = plane, 2 = quadric

lift:
  step: 0.01                      # m between central line nodes
  corridor: 0.01                  # m, half-width of the strip of points used
  jump: 0.01                      # m, height jump that drops a node
  min_points: 10
  rim: 0.002                      # m, nodes this close to the outline are extrapolated

metrics:
  overlap_field: overlap          # outline field with the overlap level 0-3 (null: none)
  convexity_field: convexity      # outline field with "up"/"down" (null: none)
  curved_threshold: 0.2           # rel_residual flag threshold (paper, section 3)
  complete_field: null            # outline field marking complete shells vs fragments (null: all complete)
  bed_ring_width: 0.05            # m, ring of bed points around each outline (orientation to the bed)
  digitising_error: 0.0005        # m, outline digitising error for the length intervals (one 0.5 mm pixel; tile job)
  uncertainty_draws: 4            # redrawn outlines per shell for the length intervals (0: none; tile job)

evaluation:                       # against the reference lines (paper, Fig. 9)
  ring_width: 0.005               # m
  rings: 6

carbonate:                        # null = the shipped EXAMPLE value (not a fit; labelled so)
  mass_a: null                    # mass [g] = mass_a * (L [m]) ** mass_b
  mass_b: null
  relation: null                  # mass | volume
  density: null                   # g/cm³, with relation volume
  l_inf: null                     # von Bertalanffy, m
  k: null                         # 1/year
  t0: null                        # years
  size_class: 0.05                # m
  age_class: 1.0                  # years
  reef_area_m2: null              # null: convex hull of the central lines
  length_column: length_3d
