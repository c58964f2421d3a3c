# oysterflow: 3D central lines of fossil oyster shells (Djuricic et al. 2016),
# tile by tile, from outlines and a TLS point cloud.
#
#   snakemake --cores 2                       # the demo reef, local
#   snakemake --cores 2 --configfile my.yaml  # your reef
#   snakemake --workflow-profile profiles/slurm --configfile my.yaml
#
# The configuration keys are documented in config/README.md, the rules in
# docs/workflow.md.

from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/data.smk"
include: "workflow/rules/store.smk"
include: "workflow/rules/tiles.smk"
include: "workflow/rules/reef.smk"


rule all:
    input:
        final_outputs(),
    default_target: True


onsuccess:
    print(results_message())
