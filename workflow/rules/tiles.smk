# Tiles: the index, and one job per tile for central lines, cleaning, clipping
# and the 3D lift, reading the tile's halo from the point store (store.smk).
#
# Incremental re-runs: a tile's table is named by its content digest
# ({tile}/{digest}.parquet: its outlines, its halo, the cloud files and the
# settings, by value; oysterflow.rebuild). When outlines change in one area,
# only the tiles whose digest changed have a missing table, so only they run,
# and they read the store, never the cloud. Their inputs are ancient(): a
# rewritten outline file, tile index or store does not make the other tiles
# run again by modification time. The index itself is rebuilt when the digest of
# all tiles changes (params.content), so an outline file saved again with the
# same content runs nothing. (Snakemake 9.27 never re-checks a job behind an
# ancient() input of a job that runs, snakemake#4166, so a digest in the tile
# jobs' params would be missed; a missing output is not: the merge runs
# whenever the index changes, and asks for the new tables.)
# COPC input needs no store: each tile reads its own bounds.


rule tiles:
    input:
        # by content (params.content), not by modification time
        tiles_input,
    output:
        TILE_INDEX,
    params:
        tile_size=tile_size_options,
        outline_options=setting_flags("layer", "id_field"),
        content=lambda wildcards: outlines_digest(),
    log:
        "logs/tiles.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "OMP_NUM_THREADS={threads} oysterflow tiles {input} -o {output} {params.tile_size}"
        " {params.outline_options} > {log} 2>&1"


rule tile:
    input:
        outlines=ancient(OUTLINES),
        tiles=ancient(TILE_INDEX),
        points=tile_points_input,
    output:
        f"{TILES_DIR}/{{tile}}/{{digest}}.parquet",
    params:
        points=tile_points_option,
        outline_options=setting_flags("layer", "id_field"),
        centerline_options=setting_flags("centerline"),
        cleaning_options=setting_flags("cleaning"),
        # and the ring of the bed fit and the redrawn outlines of the length intervals
        lift_options=setting_flags("lift", *(f"metrics.{key}" for key in TILE_METRICS)),
        crs_options=setting_flags("points_crs"),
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
