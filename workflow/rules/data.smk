# The demo reef: synthetic outlines, reference lines and point cloud with a
# known truth (oysterflow.synth, oysterflow.synth_cloud). A checkpoint, because
# the tiles, and so the jobs, are known only once the outlines exist.


checkpoint demo:
    output:
        outlines=DEMO_FILES["outlines"],
        reference=DEMO_FILES["reference"],
        points=DEMO_FILES["points"],
        truth=DEMO_FILES["truth"],
    params:
        out_dir=lambda wildcards, output: os.path.dirname(output.outlines),
        options=setting_flags("demo.n_shells", "demo.seed", "demo.density"),
    log:
        "logs/demo.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "oysterflow demo --out-dir {params.out_dir} {params.options} > {log} 2>&1"
