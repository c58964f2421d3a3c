# Reef-wide results: the merged shells table and summary, the comparison with
# reference lines, carbonate production, and the report's figures.
#
# OMP_NUM_THREADS={threads}: numpy's OpenBLAS otherwise starts a thread per core
# when it is imported, which costs each of these short jobs about 0.1 CPU-s.


rule merge:
    input:
        tables=tile_tables,
        # the outline file by content: the index changes when it does
        outlines=ancient(OUTLINES),
        # also the index itself: when `tiles` runs, the merge must run, and
        # through it the tiles whose digest (table name) changed
        index=TILE_INDEX,
    output:
        shells=report(
            f"{RESULTS}/shells.parquet", caption="../report/shells.rst", category="Tables"
        ),
        summary=report(
            f"{RESULTS}/reef_summary.csv", caption="../report/reef_summary.rst", category="Tables"
        ),
    params:
        outline_options=setting_flags("layer", "id_field"),
        metric_options=setting_flags(*MERGE_SETTINGS),
    log:
        "logs/merge.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} oysterflow merge {input.tables} -o {output.shells} --summary {output.summary}"
        " --outlines {input.outlines} {params.outline_options} {params.metric_options}"
        " > {log} 2>&1"


rule evaluate:
    input:
        shells=f"{RESULTS}/shells.parquet",
        reference=REFERENCE or [],
        outlines=ancient(OUTLINES),
    output:
        report(
            f"{EVALUATION_DIR}/table2.csv", caption="../report/table2.rst", category="Evaluation"
        ),
        report(
            f"{EVALUATION_DIR}/buffers.csv", caption="../report/buffers.rst", category="Evaluation"
        ),
        f"{EVALUATION_DIR}/per_shell.csv",
        f"{EVALUATION_DIR}/unmatched.csv",
        expand(f"{EVALUATION_DIR}/{{table}}.parquet", table=EVALUATION_TABLES),
    params:
        out_dir=lambda wildcards, output: os.path.dirname(output[0]),
        outline_options=setting_flags("layer", "id_field"),
        options=setting_flags("metrics.convexity_field", "evaluation"),
    log:
        "logs/evaluate.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} oysterflow evaluate {input.shells} --reference {input.reference}"
        " --outlines {input.outlines} {params.outline_options} {params.options}"
        " --out-dir {params.out_dir} > {log} 2>&1"


rule carbonate:
    input:
        f"{RESULTS}/shells.parquet",
    output:
        report(f"{RESULTS}/carbonate.csv", caption="../report/carbonate.rst", category="Tables"),
    params:
        options=setting_flags("carbonate"),
    log:
        "logs/carbonate.log",
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "OMP_NUM_THREADS={threads} oysterflow carbonate {input} -o {output} {params.options} > {log} 2>&1"


# One job per figure, so that they run side by side; each reads only what it draws.
rule plots:
    input:
        unpack(plot_inputs),
    output:
        report(
            f"{PLOTS_DIR}/{{figure}}.png",
            # the figure's own caption, workflow/report/<figure>.rst (params.caption)
            caption="../report/figure.rst",
            category="Figures",
        ),
    params:
        out_dir=lambda wildcards, output: os.path.dirname(output[0]),
        options=plot_options,
        caption=figure_caption,
    log:
        "logs/plots/{figure}.log",
    priority: plot_priority
    threads: 1
    conda:
        "../envs/oysterflow.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "MPLBACKEND=Agg OMP_NUM_THREADS={threads} oysterflow plots {input.shells} --out-dir {params.out_dir}"
        " --figure {wildcards.figure} {params.options} > {log} 2>&1"
