$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  oysterflow workflow configuration. Every key is documented in config/README.md.
  Lengths are metres. Unknown keys are refused, so a typo is an error that names the key.
  A key of a settings section is the field of its dataclass (config/README.md) and the
  command option --key; a default stated here is the dataclass's (tests/test_cli_options.py),
  and a key without one passes no option, leaving the dataclass's default.
type: object
additionalProperties: false
properties:
  outlines:
    type: string
    minLength: 1
    description: vector file of shell outlines (GeoPackage, Shapefile, GeoJSON, FlatGeobuf, GeoParquet)
    default: demo/outlines.gpkg
  layer:
    type: [string, "null"]
    description: layer of the outline file; null takes the only/first layer
    default: null
  id_field:
    type: [string, "null"]
    description: id field of the outlines; null auto-detects shell_id, id or fid
    default: null
  points:
    description: LAS/LAZ/COPC point cloud, as one path, a glob, or a list of paths/globs
    oneOf:
      - type: string
        minLength: 1
      - type: array
        minItems: 1
        items:
          type: string
          minLength: 1
    default: demo/cloud.laz
  points_crs:
    type: string
    enum: [check, ignore, transform]
    description: >
      how the CRS the cloud's header declares must relate to the outlines' CRS: check = a
      mismatch is an error, transform = reproject the points, ignore = trust the coordinates
    default: check
  reference:
    type: [string, "null"]
    description: optional vector file of reference (hand-drawn) central lines, matched by id
    default: null
  results:
    type: string
    minLength: 1
    description: folder of the final tables, plots and per-tile intermediates
    default: results
  tile_size:
    oneOf:
      - type: number
        exclusiveMinimum: 0
      - const: auto
    description: side of the square tiles, m, or auto (the largest whose halo fits a tile job's memory at the cloud's density); the grid is anchored at multiples of it
    default: auto
  store:
    type: object
    additionalProperties: false
    description: the point store, the cloud partitioned once into plan cells (docs/pointcloud.md)
    default: {}
    properties:
      cell_size:
        type: number
        exclusiveMinimum: 0
        description: side of the store's plan cells, m (a tile reads the cells meeting its halo)
        default: 0.5
      part_points:
        type: integer
        minimum: 1
        description: most points of one partition job; a larger LAS/LAZ file is split at LAZ chunks
        default: 20000000
      threads:
        type: [integer, "null"]
        minimum: 1
        description: threads of one partition job; null shares the cores among the parts
        default: null
  demo:
    type: object
    additionalProperties: false
    description: the synthetic demo reef, generated when outlines/points point into demo.dir
    default: {}
    properties:
      dir:
        type: string
        minLength: 1
        default: demo
      n_shells:
        type: integer
        minimum: 1
        default: 200
      seed:
        type: integer
        minimum: 0
        default: 0
      density:
        type: number
        exclusiveMinimum: 0
        description: points per cm² of the generated cloud
        default: 10.0
  centerline:
    type: object
    additionalProperties: false
    description: the fields of oysterflow.centerline.Params (its INTERNAL fields are no keys)
    default: {}
    properties:
      max_points:
        type: integer
        minimum: 8
        description: outline points after resampling (paper, Discussion)
        default: 100
      junction_share:
        type: number
        exclusiveMinimum: 0
        maximum: 0.5
        description: junctions this close to an end, as a share of the line's length, are inspected (paper 30%/70%)
        default: 0.3
      max_opening_angle:
        type: number
        exclusiveMinimum: 0
        maximum: 180
        description: a junction with a smaller opening angle marks a corner branch, degrees (paper 155)
        default: 155.0
      prune_ratio:
        type: number
        minimum: 0
        description: side branches shorter than this many inscribed radii are pruned (0 = none)
        default: 1.0
  cleaning:
    type: object
    additionalProperties: false
    description: the fields of oysterflow.clean.Cleaning
    default: {}
    properties:
      method:
        type: string
        enum: [surface, poisson, outlier, none]
        description: surface = robust local surface fit at the nodes; poisson = outlier removal then Poisson surface reconstruction (paper 2.2)
        default: surface
      outlier_neighbors:
        type: integer
        minimum: 1
        description: k of the kNN statistical outlier removal
        default: 8
      outlier_std:
        type: number
        exclusiveMinimum: 0
        description: points whose mean kNN distance exceeds mean + outlier_std * std are dropped
        default: 2.0
      poisson_depth:
        type: integer
        minimum: 4
        maximum: 14
        description: largest octree depth of the Poisson reconstruction (the depth follows poisson_cell)
        default: 8
      poisson_trim:
        type: number
        minimum: 0
        maximum: 1
        description: share of the lowest-density mesh vertices trimmed after reconstruction
        default: 0.05
      poisson_max_shift:
        type: number
        exclusiveMinimum: 0
        description: largest move of a point onto the Poisson surface, m
        default: 0.005
      poisson_cell:
        type: number
        exclusiveMinimum: 0
        description: target size of the finest Poisson octree cells, m
        default: 0.005
      fit_radius:
        type: number
        exclusiveMinimum: 0
        description: plan radius of the points of the local surface fit at a node, m
        default: 0.007
      fit_degree:
        type: integer
        enum: [1, 2]
        description: local surface fit, 1 = plane, 2 = quadric
        default: 2
  lift:
    type: object
    additionalProperties: false
    description: the fields of oysterflow.lift.Lifting (but the internal window)
    default: {}
    properties:
      step:
        type: number
        exclusiveMinimum: 0
        description: spacing of the nodes of the densified 2D central line, m
        default: 0.01
      corridor:
        type: number
        exclusiveMinimum: 0
        description: half-width of the strip of clipped points around the line that the lift uses, m
        default: 0.01
      jump:
        type: number
        exclusiveMinimum: 0
        description: a node whose Z differs from the running median of its neighbours by more is dropped, m
        default: 0.01
      min_points:
        type: integer
        minimum: 1
        description: fewer clipped points than this gives failed:no_points
        default: 10
      rim:
        type: number
        minimum: 0
        description: nodes closer than this to the outline are extrapolated from their neighbours, m
        default: 0.002
  metrics:
    type: object
    additionalProperties: false
    default: {}
    properties:
      overlap_field:
        type: [string, "null"]
        description: outline field with the overlap level (0 = free, > 0 = encrusted); null = none
        default: null
      convexity_field:
        type: [string, "null"]
        description: outline field with the convexity ("up"/"down"); null = none
        default: null
      curved_threshold:
        type: number
        exclusiveMinimum: 0
        description: rel_residual above which a shell is flagged curved/encrusted (paper 3, 20%)
      complete_field:
        type: [string, "null"]
        description: outline field marking complete shells vs fragments; null = all complete
        default: null
      bed_ring_width:
        type: number
        exclusiveMinimum: 0
        description: ring of cloud points around each outline giving the local bed, m
        default: 0.05
      digitising_error:
        type: number
        minimum: 0
        description: std of the outlines' digitising error for the length intervals, m (tile job)
      uncertainty_draws:
        type: integer
        minimum: 0
        not: {const: 1}
        description: redrawn outlines per shell for the length intervals (0 = none, else >= 2; tile job)
  evaluation:
    type: object
    additionalProperties: false
    default: {}
    description: comparison with the reference lines (paper, section 3.1, Fig. 9)
    properties:
      ring_width:
        type: number
        exclusiveMinimum: 0
        description: width of the buffer rings around each reference line, m
      rings:
        type: integer
        minimum: 1
        description: number of buffer rings
  carbonate:
    type: object
    additionalProperties: false
    default: {}
    description: >
      length -> mass -> age -> carbonate production (oysterflow carbonate). A key left null
      takes the shipped EXAMPLE value (mass_a 18000, mass_b 2.5, l_inf 0.75, k 0.10, t0 0),
      which is not a fit to data and is labelled so in carbonate.csv; fit your own with
      `oysterflow calibrate SPECIMENS.csv` and paste its output here
    properties:
      mass_a:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: a of mass [g] = a * (L [m])^b (or volume [cm³] with relation volume)
        default: null
      mass_b:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: b of mass [g] = a * (L [m])^b
        default: null
      relation:
        type: [string, "null"]
        enum: [mass, volume, null]
        description: whether a * L^b gives the mass (g) or the volume (cm³)
        default: null
      density:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: shell density, g/cm³, with relation volume (calcite 2.71)
        default: null
      l_inf:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: von Bertalanffy asymptotic length L_inf, m
        default: null
      k:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: von Bertalanffy growth constant, 1/year
        default: null
      t0:
        type: [number, "null"]
        description: von Bertalanffy age at length zero, years
        default: null
      size_class:
        type: number
        exclusiveMinimum: 0
        description: width of the size classes, m
      age_class:
        type: number
        exclusiveMinimum: 0
        description: width of the age classes, years
      reef_area_m2:
        type: [number, "null"]
        exclusiveMinimum: 0
        description: outlined reef area for the production per m²; null = convex hull of the lines
        default: null
      length_column:
        type: string
        enum: [length_3d, length_2d]
        description: which length the mass relation takes
required: [outlines, points]
