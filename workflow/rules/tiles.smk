# Tiles: the index, one streaming pass writing each tile's points, and one job
# per tile for central lines, cleaning, clipping and the 3D lift.
#
# Incremental re-runs: a tile's table is named by its content digest
# ({tile}/{digest}.parquet: its outlines, its halo, the cloud files and the
# tool settings). When outlines change in one area, only the tiles whose digest
# changed have a missing table, so only they run. Their inputs are ancient():
# a rewritten outline file, tile index or tile-points folder does not make the
# other tiles run again by modification time. (Snakemake 9.27 never re-checks
# a job behind an ancient() input of a job that runs, snakemake#4166, so a
# digest in params would be missed; a missing output is not: the merge runs
# whenever the index changes, and asks for the new tables.)
#
# The tiling pass (LAS/LAZ only) depends on the index by modification time: a
# tile whose halo grew needs its new points, so the pass runs again whenever
# the index changes. It writes only the points near an outline (--outlines).
# COPC input needs no pass: each tile reads its own bounds.


rule tiles:
    input:
        OUTLINES,
    output:
        TILE_INDEX,
    params:
        tile_size=config["tile_size"],
        outline_options=outline_options(),
    log:
        "logs/tiles.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "oysterflow tiles {input} -o {output} --tile-size {params.tile_size}"
        " {params.outline_options} > {log} 2>&1"


rule tile_points:
    input:
        points=POINTS,
        tiles=TILE_INDEX,
        outlines=OUTLINES,
    output:
        directory(f"{TILES_DIR}/points"),
    params:
        crs_options=crs_options(),
        outline_options=outline_options(),
    log:
        "logs/tile_points.log",
    # lazrs decodes on every CPU it may use: the job says so
    threads: workflow.cores
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=120,
    shell:
        "oysterflow tile-points {input.points} --tiles {input.tiles} --out-dir {output}"
        " --outlines {input.outlines} {params.outline_options} --threads {threads}"
        " {params.crs_options} > {log} 2>&1"


rule tile:
    input:
        outlines=ancient(OUTLINES),
        tiles=ancient(TILE_INDEX),
        points=tile_points_input,
    output:
        f"{TILES_DIR}/{{tile}}/{{digest}}.parquet",
    params:
        points=tile_points_option,
        outline_options=outline_options(),
        centerline_options=centerline_options(),
        cleaning_options=cleaning_options(),
        lift_options=lift_options(),
        crs_options=crs_options(),
    log:
        "logs/tile/{tile}/{digest}.log",
    priority: tile_priority
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} oysterflow tile {wildcards.tile} --tiles {input.tiles}"
        " --outlines {input.outlines} {params.outline_options} --points {params.points}"
        " {params.crs_options} {params.centerline_options} {params.cleaning_options}"
        " {params.lift_options}"
        " -o {output} > {log} 2>&1"
