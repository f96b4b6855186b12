#!/usr/bin/env bash
# Regenerates the figures quoted in README.md and docs/. Each section prints the exact
# command behind a figure, runs it, and keeps its output in OUT/<section>.txt.
#
#   scripts/figures.sh [OUT] [SECTION...]
#
# Sections: results, sweep, robustness, core, recording, bench, bench60, scale, verdict,
# lockstep, probe, doctor, memory, hour, suite. With no section, all of them run (about 45 minutes on a 2-vCPU
# VM; `bench60`, `verdict` and `suite` are the long ones). The tracking results are deterministic: any machine
# prints the same digits. The timing figures are this machine's and vary run to run;
# docs/speed.md names the machine and the commit they were measured on.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-figures}
shift || true
sections=("$@")
[ ${#sections[@]} -gt 0 ] || sections=(results sweep robustness core recording bench bench60 scale verdict lockstep probe doctor suite)
mkdir -p "$out"
rig=./target/release/rig
cargo build --release --workspace --bins >/dev/null

run() { # run SECTION COMMAND...: print the command, run it, keep its output
  local sec=$1
  shift
  echo "\$ $*" | tee -a "$out/$sec.txt"
  "$@" 2>&1 | tee -a "$out/$sec.txt"
  echo | tee -a "$out/$sec.txt"
}

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

for sec in "${sections[@]}"; do
  : >"$out/$sec.txt"
  case $sec in
    results) # docs/results.md, "The tables" (the four tables, and the paper's spiral on hummingbird)
      run "$sec" $rig compare --scenario fixed-point --no-plots --out "$tmp"
      run "$sec" $rig compare --scenario spiral --no-plots --out "$tmp"
      run "$sec" $rig compare --airframe hummingbird --scenario fixed-point --no-plots --out "$tmp"
      run "$sec" $rig compare --airframe hummingbird --scenario spiral-feasible --no-plots --out "$tmp"
      run "$sec" $rig compare --airframe hummingbird --scenario spiral --no-plots --out "$tmp"
      ;;
    sweep) # docs/results.md, "Alpha sweep"
      run "$sec" $rig sweep-alpha --scenario spiral --alphas 0.01,0.05,0.1,0.2 --no-plots --out "$tmp"
      ;;
    robustness) # docs/results.md, the "Robustness" bullet: mass mismatch, side force, noise
      run "$sec" $rig compare --airframe hummingbird --scenario spiral-feasible \
        --config examples/gusty-mismatch.toml --no-plots --out "$tmp"
      ;;
    core) # docs/speed.md, "The pure core"
      run "$sec" cargo bench -p quadrig --bench steps
      ;;
    recording) # docs/recordings.md, "Size and speed, 100 s at 1 kHz": size against the CSV, and times
      for sc in spiral fixed-point; do
        rec="$tmp/rec-$sc"
        run "$sec" $rig sim --scenario "$sc" --duration 100 --no-plots --csv --out "$rec"
        d=$(ls -d "$rec"/*/)
        mcap=$(stat -c %s "$d/flight.mcap")
        csv=$(stat -c %s "$d/telemetry.csv")
        awk -v s="$sc" -v a="$mcap" -v b="$csv" 'BEGIN { printf "%s: flight.mcap %d bytes, \
telemetry.csv %d bytes: %.4f of the CSV (goal <= 1/3), %.1f bytes per cycle\n\n", s, a, b,
          a / b, a / 100000 }' | tee -a "$out/$sec.txt"
        mv "$d/telemetry.csv" "$tmp/sim.csv"
        run "$sec" /usr/bin/time -f "%e s wall" $rig export "$d" --csv
        cmp "$tmp/sim.csv" "$d/telemetry.csv" &&
          printf 'rig export --csv: byte-identical to --csv\n\n' | tee -a "$out/$sec.txt"
        run "$sec" /usr/bin/time -f "%e s wall" $rig report "$d" --no-plots
        if [ -x .venv-ci/bin/python ]; then
          run "$sec" /usr/bin/time -f "%e s wall" .venv-ci/bin/python tests/python/check_flight.py "$d"
        fi
      done
      # The zstd levels: size and time of the same spiral.
      for c in zstd-1 zstd-3 zstd-9 zstd-12 zstd zstd-19; do
        rec="$tmp/rec-$c"
        { /usr/bin/time -f "%e s wall, %U s user" $rig sim --scenario spiral --duration 100 \
          --no-plots --json --compression "$c" --out "$rec" >/dev/null; } 2>&1 |
          sed "s/^/--compression $c: /" | tee -a "$out/$sec.txt"
        d=$(ls -d "$rec"/*/)
        echo "--compression $c: flight.mcap $(stat -c %s "$d/flight.mcap") bytes" |
          tee -a "$out/$sec.txt"
      done
      # The wall time of the default recording (no plots, no CSV), five times.
      cmd=($rig sim --scenario spiral --duration 100 --no-plots --json --out "$tmp/rec-time")
      echo "\$ 5 x /usr/bin/time -f '%e s wall, %U s user' ${cmd[*]} >/dev/null" | tee -a "$out/$sec.txt"
      for i in 1 2 3 4 5; do
        { /usr/bin/time -f "%e s wall, %U s user" "${cmd[@]}" >/dev/null; } 2>&1 | tee -a "$out/$sec.txt"
      done
      echo | tee -a "$out/$sec.txt"
      ;;
    bench) # docs/speed.md, "The three-process rig", 5 s per point
      run "$sec" $rig bench --rates 250,500,1000,2000,4000 --seconds 5 --no-plots --out "$tmp"
      ;;
    bench60) # docs/speed.md, "The three-process rig", the 60 s figures at 1 kHz
      run "$sec" $rig bench --rates 1000 --seconds 60 --load idle --no-plots --out "$tmp"
      ;;
    scale) # docs/speed.md, "Campaigns": 5 controllers x 1000 Monte Carlo flights of 10 s at 1 kHz
      run "$sec" /usr/bin/time -f "%e s wall, %U s user" $rig montecarlo -n 1000 \
        --airframe hummingbird --scenario spiral-feasible --no-plots --out "$tmp/scale"
      ;;
    verdict) # docs/campaigns.md, "Does FOBSMC beat BC, SMC and BSMC when all are tuned alike?"
      # (about 10 min on an idle 2-vCPU VM)
      for af in hummingbird:spiral-feasible paper:fixed-point; do
        a=${af%%:*}
        s=${af##*:}
        run "$sec" $rig tune --airframe "$a" --scenario "$s" --budget 240 --train 8 \
          --holdout 32 --seed 1 --out "$tmp/$a-tune"
        run "$sec" $rig montecarlo --config "$tmp/$a-tune/tuned.toml" --airframe "$a" \
          --scenario "$s" -n 200 --seed 2 --no-plots --out "$tmp/$a-mc"
      done
      ;;
    lockstep) # docs/speed.md, the "Lockstep" bullet: steps per second
      run "$sec" $rig run --mode lockstep --duration 10 --no-plots --out "$tmp"
      ;;
    probe) # docs/host-checks.md, "rig probe": the probe with and without keep-awake
      run "$sec" $rig probe --seconds 5
      run "$sec" $rig probe --seconds 5 --no-keep-awake
      ;;
    doctor) # docs/host-checks.md, "rig doctor"
      run "$sec" $rig doctor
      ;;
    memory) # README, "Long flights at constant memory": peak RSS, disk and drain CPU
      # against the flight's length, lockstep at 1 kHz (the 3600 s flight takes about 3 min)
      for d in 10 100 1000 3600; do
        run "$sec" sh -c "/usr/bin/time -v $rig run --mode lockstep --duration $d --no-plots --json --out $tmp/mem \
          > $tmp/mem-$d.json 2> $tmp/mem-$d.time; \
          python3 -c \"import json,os; r=json.load(open('$tmp/mem-$d.json')); t=r['timing']; d=r['run_dir']; \
          print($d, 's:', [t[k]['max_rss_kib'] for k in ('plant','ctrl','mixer')], 'KiB per process,', \
          r['drain']['launcher_max_rss_kib'], 'KiB launcher,', os.path.getsize(d+'/flight.mcap'), 'bytes flight.mcap,', \
          r['drain']['cpu_ns']/1e9, 's drain CPU, lost', r['drain']['lost'])\""
      done
      ;;
    hour) # README, "Long flights at constant memory": one realtime hour at 1 kHz
      run "$sec" $rig run --duration 3600 --no-plots --out "$tmp/hour"
      ;;
    suite) # docs/testing.md, "Timing tests on a noisy host": the test command 10 times quiet,
      # 10 beside stress-ng
      for load in quiet stress; do
        pid=
        if [ $load = stress ]; then
          command -v stress-ng >/dev/null || { echo "stress-ng not installed" | tee -a "$out/$sec.txt"; continue; }
          stress-ng --cpu 2 --timeout 0 >/dev/null 2>&1 &
          pid=$!
        fi
        for i in $(seq 1 10); do
          log="$tmp/suite-$load-$i.log"
          set +e
          cargo test --release --workspace >"$log" 2>&1
          rc=$?
          set -e
          awk -v l="$load" -v i="$i" -v rc="$rc" '/^test result:/ { p += $4; f += $6 }
            END { printf "%s run %d: exit %d, %d passed, %d failed\n", l, i, rc, p, f }' "$log" |
            tee -a "$out/$sec.txt"
        done
        [ -z "$pid" ] || kill "$pid"
      done
      ;;
    *)
      echo "unknown section: $sec" >&2
      exit 2
      ;;
  esac
done
echo "outputs in $out/"
