#!/bin/bash
# madiff prepare as a Slurm job array: array task k prepares shard k of N (N = the array size).
# See docs/prepare.md.
#
#   sbatch --array=0-15 deploy/slurm/prepare.sbatch egopat3d /data/EgoPAT3D-postproc train --homographies
#
# Arguments: FORMAT ROOT SPLIT, then any further `madiff prepare` flags (at least --homographies
# and/or --hands). `madiff` reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and
# SLURM_ARRAY_TASK_COUNT itself; the array must be contiguous with step 1 (0-15 or 1-16, not 0-30:2).
# Set MADIFF to the binary's path when it is not on PATH. A task exits 1 when one of its clips
# failed (listed in ROOT/prepare-report-shard-I-of-N.json); resubmit just that task, e.g.
# `sbatch --array=3 …`, after fixing the input: finished clips are skipped.
#SBATCH --job-name=madiff-prepare
#SBATCH --array=0-7
#SBATCH --cpus-per-task=4
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --output=madiff-prepare-%A_%a.log

set -euo pipefail
if [ "$#" -lt 4 ]; then
    echo "usage: sbatch --array=0-(N-1) $0 FORMAT ROOT SPLIT --homographies|--hands [more madiff prepare flags]" >&2
    exit 2
fi
format=$1 root=$2 split=$3
shift 3
exec "${MADIFF:-madiff}" prepare --format "$format" --root "$root" --split "$split" \
    --jobs "${SLURM_CPUS_PER_TASK:-1}" --quiet "$@"
