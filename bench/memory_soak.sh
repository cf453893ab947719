#!/usr/bin/env bash
# Soak of the memory limits (docs/reliability.md, "Memory"): the hostile
# uploads and downloads of server/tests/memory_limits.rs, round after round
# for SECONDS (default 120) against one server under an address-space limit,
# printing rounds and resident memory. Usage: bench/memory_soak.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
TRACKERR_SOAK_SECONDS="${1:-120}" cargo test -p trackerr-server --test memory_limits \
  soak_hostile_uploads_within_an_address_space_limit -- --ignored --nocapture
