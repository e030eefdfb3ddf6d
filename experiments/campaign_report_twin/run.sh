#!/usr/bin/env bash
# A tiny twin campaign through `fbtrack batch` and its campaign page (README.md).
# Usage: experiments/campaign_report_twin/run.sh [OUT]   (default: ./output, git-ignored)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$here/output}
fb=${FBTRACK:-$here/../../.venv/bin/fbtrack}
py=${PYTHON:-$here/../../.venv/bin/python}
mkdir -p "$out/runs"
# Two burning brands and the day's reference ball, one air mapping (--air-seed): one day.
for seed in 31 32; do
  [ -d "$out/runs/brand$seed" ] || nice -n 10 "$fb" synth --preset standard --seconds 8 \
    --scale 0.5 --seed "$seed" --air-seed 30 -q "$out/runs/brand$seed"
done
[ -d "$out/runs/ref" ] || nice -n 10 "$fb" synth --preset reference --seconds 8 --scale 0.5 \
  --seed 5030 --air-seed 30 -q "$out/runs/ref"
cat > "$out/campaign.toml" <<TOML
[campaign]
name = "twin-campaign-report"
results = "campaign"
fit = "day"
mcmc = false

[[day]]
name = "day1"
experiments = ["runs/brand*"]
reference = ["runs/ref"]
TOML
start=$(date +%s)
nice -n 10 "$fb" batch "$out/campaign.toml" --workers 1 || true
echo "batch: $(( $(date +%s) - start )) s"
nice -n 10 "$py" "$here/summarise.py" "$out" > "$here/summary.json"
cat "$here/summary.json"
