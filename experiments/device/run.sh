#!/usr/bin/env bash
# experiments/device/run.sh TARGET [MAKE_VAR=VALUE ...]: one make target on the GPU machine.
#   e.g. experiments/device/run.sh ablation-gpu H=all
#        experiments/device/run.sh bench-gpu ARGS="--solve-only --tag solve"
# Sets up the carried wheels (setup.sh), runs `make TARGET` under a time limit a little
# shorter than the device's, logs to experiments/logs/TARGET.log, and packs every file the
# run wrote under experiments/ into $OUT/TARGET.tar.gz.00, .01, ... (with the log and
# requirements-gpu.lock, the packages as run there: setup.sh), so even a run cut off by
# the limit brings back what it wrote. Parts of 15 MiB (PART_MIB): the machine returns
# files of at most 16 MiB (eight of them), and Table II's 22 policies pack to more than one.
# Unpack here with `cat TARGET.tar.gz.* | tar -xz`.
set -u
target=${1:?usage: experiments/device/run.sh TARGET [MAKE_VAR=VALUE ...]}
shift
source experiments/device/setup.sh
export BALLBEAM_GIT_COMMIT=${BALLBEAM_GIT_COMMIT:-unknown}
mkdir -p experiments/logs
stamp=$(mktemp)
log=experiments/logs/$target.log
timeout "${RUN_LIMIT_S:-560}" make --no-print-directory "$target" "$@" 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
pack=${OUT:-.}/$target.tar.gz
{ find experiments -type f -newer "$stamp" -print0; printf 'requirements-gpu.lock\0'; } |
  tar -czf "$pack" --null -T -
files=$(tar -tzf "$pack" | wc -l)
split -d -b "${PART_MIB:-15}M" "$pack" "$pack." && rm "$pack"
echo "run.sh: make $target exited $status; $files file(s) in $(ls "$pack".* | wc -l) part(s) $target.tar.gz.NN"
exit "$status"
