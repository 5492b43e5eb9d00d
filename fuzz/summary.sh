#!/usr/bin/env bash
# Print the results table of docs/FUZZING.md from fuzz/logs/*.log and the corpora (run after run.sh).
cd "$(dirname "$0")"
echo "| target | seconds | executions | exec/s | corpus at the end (libFuzzer corp:) | corpus files on disk (size) | cov | ft | peak RSS MB | crashes |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
for log in logs/*.log; do
  t=$(basename "$log" .log)
  secs=$(grep -oE "^Done [0-9]+ runs in [0-9]+ second" "$log" | grep -oE "[0-9]+ second" | grep -oE "[0-9]+")
  runs=$(grep -oE "^stat::number_of_executed_units: *[0-9]+" "$log" | grep -oE "[0-9]+$")
  rate=$(grep -oE "^stat::average_exec_per_sec: *[0-9]+" "$log" | grep -oE "[0-9]+$")
  last=$(grep -E "(DONE|pulse|NEW|REDUCE|INITED) +cov" "$log" | tail -1)
  cov=$(echo "$last" | grep -oE "cov: [0-9]+" | grep -oE "[0-9]+")
  ft=$(echo "$last" | grep -oE "ft: [0-9]+" | grep -oE "[0-9]+")
  corp=$(echo "$last" | grep -oE "corp: [0-9]+/[0-9]+[a-zA-Z]*" | cut -d' ' -f2)
  rss=$(grep -oE "^stat::peak_rss_mb: *[0-9]+" "$log" | grep -oE "[0-9]+$")
  files=$(find "corpus/$t" -type f 2>/dev/null | wc -l)
  size=$(du -sh "corpus/$t" 2>/dev/null | cut -f1)
  crashes=$(find "artifacts/$t" -type f 2>/dev/null | wc -l)
  echo "| \`$t\` | ${secs:-?} | ${runs:-?} | ${rate:-?} | ${corp:-?} | $files ($size) | ${cov:-?} | ${ft:-?} | ${rss:-?} | $crashes |"
done
