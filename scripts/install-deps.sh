#!/usr/bin/env bash
# Installs pwmerge's build and test dependencies from Debian 12 packages. Nothing else is
# downloaded, at this step or at build time.
set -euo pipefail
packages=(
  build-essential cmake git
  libeigen3-dev libsuitesparse-dev libopenblas-dev
  liblcm-dev liblcm-bin
  libcli11-dev nlohmann-json3-dev libssl-dev libre2-dev libyaml-cpp-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  pybind11-dev python3-dev python3-numpy python3-pytest
  liblcm-java default-jdk-headless iproute2
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  sudo_cmd=()
  [[ $(id -u) -ne 0 ]] && sudo_cmd=(sudo)
  export DEBIAN_FRONTEND=noninteractive
  "${sudo_cmd[@]}" apt-get update -qq || true
  "${sudo_cmd[@]}" apt-get install -y --no-install-recommends "${missing[@]}"
fi
