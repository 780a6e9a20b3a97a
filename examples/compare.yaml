# pwmerge run examples/compare.yaml — five merge methods on the example bank, side by side.
# Paths are relative to this file's folder: examples/merge_wa.sh copies it beside the bank it
# synthesises (bank/base, bank/experts, bank/calib.safetensors) and runs it there.
base: bank/base
experts_dir: bank/experts
calibration: bank/calib.safetensors     # for ssr
interface: auto                         # gr00t-n1.5: the action interface stays frozen
output: {dir: compare, format: checkpoint}
evaluate: {proxies: true}               # retention, cosine, relative norm per output; compare/report.html
merges:
  - {method: wa}
  - method: ties
    lambda: [0.8, 1.0]                  # a list is a grid axis; lambda values share one merge
    density: [0.1, 0.2]
  - {method: iso-cts, lambda: 0.4}      # the paper's validated lambdas
  - {method: tsv, lambda: 0.3}
  - {method: ssr}
