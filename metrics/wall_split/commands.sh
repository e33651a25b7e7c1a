# The wall-pose split of session 49 (docs/results.md, "The wall poses"), from committed runs only.
# Every run is on the params of metrics/share_trials/run2000 (trials keyed by index; the headline's
# params draw the same scenes). About 10 s each on 2 cores.
P=metrics/share_trials; W=metrics/wall_split; RP=$P/run2000/params.yaml
# 6600 trials per group: MVPNet and the 16-view oracle (sessions 36-37)
python scripts/wall_split.py $P/run2000/results.json+$P/continued/results_2000-4299.json+$P/continued/results_4300-6599.json \
    --methods optimized,oracle --share oracle --params $RP --json $W/oracle6600.json --markdown $W/oracle6600.md
# trials 0-1999: with the label (session 38's run) and the heuristic (session 39's)
python scripts/wall_split.py metrics/view_gaps/default_label.json $P/run2000/results.json metrics/moonshot2000/heuristic_random.json \
    --methods optimized,label,oracle,heuristic --share oracle,label --pairs optimized-label --params $RP \
    --json $W/label2000.json --markdown $W/label2000.md --figure reports/figures/fig_wall_split.png
# the headline's 400 trials (session 49's make results): the re-ranked labels beside the rest
python scripts/wall_split.py metrics/results.json --methods optimized,label,label_admissible,label_nearest,world_mean,heuristic,oracle \
    --share oracle --params $RP --json $W/headline.json --markdown $W/headline.md
# the same trials: the networks trained on the re-ranked labels and on half wall poses (sessions 33-35)
python scripts/wall_split.py metrics/results.json --as adm_net=metrics/admissible/results.json --as adm_net_s1=metrics/admissible/results_s1.json \
    --as near_net=metrics/nearest/results.json --as near_net_s1=metrics/nearest/results_s1.json --as wall_net=metrics/wall/results.json \
    --methods optimized,adm_net,adm_net_s1,near_net,near_net_s1,wall_net,label_admissible,oracle --share oracle --params $RP \
    --json $W/networks400.json --markdown $W/networks400.md
# trials 0-1999: the re-ranked labels, run for this split (session 49, 659 s alone on the cores;
# its initial and label outcomes equal metrics/view_gaps/default_label.json's, trial for trial;
# admissible2000.json is its metrics trimmed to the counts):
#   mvp results --params metrics/share_trials/run2000/params.yaml --trials 2000 --cgn-trials 0 \
#     --methods initial,label,label_admissible,label_nearest --checkpoint models/mvpnet.pt \
#     --optima data/optima.json --samples data/samples.zarr --metrics admissible2000.json
# and the privileged ceiling: a re-ranked label at the wall poses, MVPNet elsewhere
python scripts/wall_split.py metrics/view_gaps/default_label.json $W/admissible2000.json $P/run2000/results.json \
    --methods optimized,label,label_admissible,label_nearest,oracle --share oracle \
    --hybrid gated_admissible=label_admissible:optimized --hybrid gated_nearest=label_nearest:optimized \
    --pairs label_admissible-optimized,gated_admissible-optimized --params $RP \
    --json $W/admissible2000_split.json --markdown $W/admissible2000_split.md
# the TSDF detector (never used for the labels), trials 0-1999 of session 39 (no oracle in that run)
python scripts/wall_split.py metrics/tsdf2000/joined.json --methods optimized,heuristic --share heuristic \
    --detector tsdf --params metrics/tsdf2000/params.yaml --json $W/tsdf2000.json --markdown $W/tsdf2000.md
# the upper ceiling on 6600 trials: the oracle's own choice at the wall poses, MVPNet elsewhere
python scripts/wall_split.py $P/run2000/results.json+$P/continued/results_2000-4299.json+$P/continued/results_4300-6599.json \
    --methods optimized,oracle --share oracle --hybrid gated_oracle=oracle:optimized --pairs gated_oracle-optimized \
    --params $RP --json $W/oracle6600_gated.json --markdown $W/oracle6600_gated.md
# trials 2000-6599 of the re-ranked labels (session 49, 1436 s; its initial and label outcomes equal
# sessions 37's runs on the trials they share; admissible2000-6599.json is its metrics trimmed):
#   mvp results --params metrics/share_trials/run2000/params.yaml --first-trial 2000 --trials 4600 \
#     --cgn-trials 0 --methods initial,label,label_admissible,label_nearest --checkpoint models/mvpnet.pt \
#     --optima data/optima.json --samples data/samples.zarr --metrics admissible2000-6599.json
# and the privileged ceiling on all 6600 trials
python scripts/wall_split.py $P/run2000/results.json+$P/continued/results_2000-4299.json+$P/continued/results_4300-6599.json \
    $W/admissible2000.json+$W/admissible2000-6599.json --methods optimized,label,label_admissible,oracle --share oracle \
    --hybrid gated_admissible=label_admissible:optimized --hybrid gated_oracle=oracle:optimized \
    --pairs label_admissible-optimized,gated_admissible-optimized --params $RP \
    --json $W/admissible6600_split.json --markdown $W/admissible6600_split.md
