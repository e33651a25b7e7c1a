# The wall-pose policy of session 50 (docs/wall_policy.md): two stores, two networks, routed
# checkpoints, their mvp results runs on the trials of metrics/share_trials/run2000, and the
# split tables. The stores and checkpoints are not committed (S below); the runs' metrics are,
# trimmed to what scripts/wall_split.py reads (results_*.json). Times: AVX-512 EPYC, 2 cores.
S=${S:-/tmp/wall_policy}; W=metrics/wall_policy; RP=metrics/share_trials/run2000/params.yaml
mkdir -p $S
# the stores (24 s and 32 s) and the networks (289 s and 425 s, the second beside tests)
for n in primary wall; do
  mvp samples --optima data/optima.json --out $S/$n.zarr --summary $W/samples_$n.json --params $W/params_$n.yaml
  mvp train --samples $S/$n.zarr --model-out $S/$n.pt --metrics $W/train_$n.json --live-dir $S/live_$n --params $W/params_$n.yaml
done
# the networks' test errors split at the wall poses, and where their predictions leave the region (45 s)
python scripts/wall_errors.py --params params.yaml --run primary=$S/primary.pt@$S/primary.zarr \
  --run default=models/mvpnet.pt@$S/primary.zarr --run wall=$S/wall.pt@$S/primary.zarr \
  --run primary=$S/primary.pt@data/samples.zarr --run default=models/mvpnet.pt@data/samples.zarr \
  --run primary=$S/primary.pt@$S/wall.zarr --run default=models/mvpnet.pt@$S/wall.zarr --run wall=$S/wall.pt@$S/wall.zarr \
  --paired default,primary --paired default,wall --paired primary,wall --json $W/wall_errors.json | tee $W/wall_errors.md
# the routed checkpoints
mvp route --primary $S/primary.pt --wall $S/wall.pt --out $S/routed_all.pt --on non_finite,azimuth,elevation,distance,sight_line
mvp route --primary $S/primary.pt --wall $S/wall.pt --out $S/routed.pt           # --on azimuth,sight_line
mvp route --primary models/mvpnet.pt --wall $S/wall.pt --test $S/primary.pt --out $S/tested.pt
# physics: trials 0-1999 per group (each 10-12 min alone on the cores), and 2000-6599 of `tested`
for n in routed_all routed primary tested; do
  mvp results --params $RP --trials 2000 --cgn-trials 0 --methods initial,optimized --checkpoint $S/$n.pt \
    --optima data/optima.json --samples data/samples.zarr --metrics $S/results_$n.json --report $S/results_$n.md --plots $S/plots_$n
done
mvp results --params $RP --first-trial 2000 --trials 4600 --cgn-trials 0 --methods initial,optimized --checkpoint $S/tested.pt \
  --optima data/optima.json --samples data/samples.zarr --metrics $S/results_tested_2000-6599.json --report $S/results_tested_2000-6599.md --plots $S/plots_tested_b
# trimmed copies, committed: the counts, timings and each trial's route
for f in $S/results_*.json; do
python - "$f" "$W/$(basename $f)" <<'PY'
import json, sys
KEEP = ("antipodal", "ci", "timing", "per_trial", "clamps", "label_error_m", "per_object")
r = json.load(open(sys.argv[1]))
out = {k: r[k] for k in KEEP if k in r}
out["per_trial_view"] = {g: {k: v[k] for k in ("trial", "object", "clamp", "routed") if k in v}
                         for g, v in r.get("per_trial_view", {}).items()}
json.dump(out, open(sys.argv[2], "w"))
PY
done
# the split tables, from the committed runs only (about 10 s each)
P=metrics/share_trials
python scripts/wall_split.py $P/run2000/results.json --as primary=$W/results_primary.json --as routed_all=$W/results_routed_all.json \
  --as routed=$W/results_routed.json --as tested=$W/results_tested.json --methods optimized,primary,routed_all,routed,tested,oracle \
  --share oracle --pairs primary-optimized,routed_all-optimized,routed-optimized,tested-optimized,routed-primary \
  --params $RP --json $W/split2000.json --markdown $W/split2000.md
# 6600 trials per group: `tested` against the default, the re-ranked label and the oracle (sessions 36-37, 49)
python scripts/wall_split.py $P/run2000/results.json+$P/continued/results_2000-4299.json+$P/continued/results_4300-6599.json \
  metrics/wall_split/admissible2000.json+metrics/wall_split/admissible2000-6599.json \
  --as tested=$W/results_tested.json+$W/results_tested_2000-6599.json --methods optimized,tested,label_admissible,oracle \
  --share oracle --pairs tested-optimized --hybrid gated_admissible=label_admissible:optimized \
  --params $RP --json $W/split6600.json --markdown $W/split6600.md
# compositions by route (no run of their own): `routed`'s answers where it handed over and the
# default's elsewhere is `tested` (their difference reads 0 on every trial: the route moves no
# other draw), and `routed_all`'s likewise is routing on every clamp reason with the default's answers
python scripts/wall_split.py $P/run2000/results.json --as routed=$W/results_routed.json --as routed_all=$W/results_routed_all.json \
  --as tested=$W/results_tested.json --by-route composed=routed:optimized --by-route composed_all=routed_all:optimized \
  --methods optimized,tested,composed,composed_all,oracle --share oracle --pairs tested-composed,composed_all-optimized \
  --params $RP --json $W/by_route2000.json --markdown $W/by_route2000.md
