# GPU run 7 (issue 5): the observation-subset ablation, 4 subsets x 5 seeds in one vmapped
# program (the full-8 subset is Table I's identical run and is reused from table1.json),
# then the robustness suite at the full protocol (1000 episodes x 10 s per condition).
source experiments/device/setup.sh
BALLBEAM_COMMAND="make obs-ablation-gpu" timeout 420 python3 -m ballbeam_mjx ablation --preset gpu --hypothesis obs
cp experiments/results/table3.json experiments/results/obs_ablation.png $OUT/
BALLBEAM_COMMAND="make robustness-gpu" timeout 200 python3 -m ballbeam_mjx robustness --preset gpu
cp experiments/results/table4.json experiments/results/robustness_sr.png $OUT/
