# The point store: the cloud partitioned once into plan cells, whatever the
# outlines (oysterflow.tiling.store). One job per LAS/LAZ file, or per range of its
# LAZ chunks when it holds more than store.part_points points; on SLURM they
# run side by side on different nodes. A part is rebuilt only when its cloud
# file or the store settings change, never because outlines changed; tile
# jobs read from it the cells that meet their halo. COPC input needs no store.


rule partition:
    input:
        lambda wildcards: store_part(wildcards)["points"],
    output:
        f"{STORE_DIR}/{{part}}.cells",
    params:
        part=lambda wildcards: store_part(wildcards)["part"],
        parts=lambda wildcards: store_part(wildcards)["parts"],
        cell_size=config["store"]["cell_size"],
        store_format=STORE_FORMAT,
    log:
        "logs/partition/{part}.log",
    # lazrs decodes on the job's threads; several parts share the cores
    threads: partition_threads
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=60,
    shell:
        "oysterflow partition {input} -o {output} --part {params.part} --parts {params.parts}"
        " --cell-size {params.cell_size} --threads {threads} > {log} 2>&1"
