# GPU run 7 (issue 5): the observation-subset ablation, 4 subsets x 5 seeds in one vmapped
# program (the full-8 subset is Table I's identical run and is reused from table1.json).
# The robustness suite is evaluation only: make robustness-full on the CPU, or add
#   BALLBEAM_COMMAND="make robustness-gpu" python3 -m ballbeam_mjx robustness --preset gpu
source experiments/device/setup.sh
BALLBEAM_COMMAND="make obs-ablation-gpu" timeout 540 python3 -m ballbeam_mjx ablation --preset gpu --hypothesis obs
cp experiments/results/table3.json experiments/results/obs_ablation.png $OUT/
