# Read by the Snakemake workflow catalog (https://snakemake.github.io/snakemake-workflow-catalog/):
# how to deploy and run this workflow on one's own data.
usage:
  mandatory-flags:
    desc: >
      None beyond --cores (or a profile). Deploy the workflow into a folder of your own
      (snakedeploy deploy-workflow, or a `module` in your Snakefile), put your outlines
      and scans in config/config.yaml (keys in config/README.md), and run. As shipped,
      the config runs on a synthetic demo reef the workflow generates itself.
    flags: "--cores 2"
  software-stack-deployment:
    conda: true
    apptainer: false
    apptainer+conda: false
  report: true
