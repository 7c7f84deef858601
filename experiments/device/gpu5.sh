# GPU run 5: Table II alone (4 caps x 5 seeds vmapped in one program), 20M steps per run
# (the Table I budget, so that H3 compares observations at equal training).
source experiments/device/setup.sh
BALLBEAM_COMMAND="make ablation-gpu H=all" timeout 560 python3 -m ballbeam_mjx ablation --preset gpu
cp experiments/results/table2.json experiments/results/ablation_timeseries.png $OUT/
