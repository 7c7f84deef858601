# GPU run 7 (issue 5): the observation-subset ablation, 5 subsets x 5 seeds in one vmapped
# program at 10M env steps per run (make obs-ablation-gpu). The robustness suite is
# evaluation only and ran on the CPU at the full protocol (make robustness-full): failed
# machine starts left too little device time for both.
source experiments/device/setup.sh
BALLBEAM_COMMAND="make obs-ablation-gpu" timeout 330 python3 -m ballbeam_mjx ablation --preset gpu --hypothesis obs --steps 10000000
cp experiments/results/table3.json experiments/results/obs_ablation.png $OUT/
