#!/usr/bin/env bash
# How much the commits since BASE add up to, in the two measures a submission is held to:
#
#   scripts/change_size.sh BASE        (BASE: the commit the session started from, e.g. origin's main)
#
# - diffs: every commit's diff as text (binary files as git's --binary patches), added up; a file added
#   in one commit and removed in a later one counts twice, and a removed file counts as much as an added one.
# - blobs: the bytes of every file version added or removed by those commits (the uncompressed bound).
# - packed: the commits' objects as `git bundle` packs them.
# A submission may have at most 256 MiB of diffs and 512 MiB packed: replacing the 66 MB shipped model is
# ~130 MB of diffs by itself, so ship a model and remove old datasets in different sessions.
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ $# -ne 1 ]]; then
    echo "usage: scripts/change_size.sh BASE" >&2
    exit 2
fi
base=$1
git rev-parse --verify --quiet "$base^{commit}" >/dev/null || { echo "change_size: no commit $base" >&2; exit 2; }

mib() { awk -v b="$1" 'BEGIN { printf "%.1f MiB", b / 1048576 }'; }

commits=$(git rev-list --count "$base"..HEAD)
diffs=0
for commit in $(git rev-list "$base"..HEAD); do
    bytes=$(git show --binary --format= "$commit" | wc -c)
    diffs=$(( diffs + bytes ))
done
# Every blob a commit adds or removes (raw diff: old and new object ids, zeros for none).
blobs=$(git log --format= --raw --no-abbrev --no-renames "$base"..HEAD \
    | awk '{ if ($3 !~ /^0+$/) print $3; if ($4 !~ /^0+$/) print $4 }' \
    | git cat-file --batch-check='%(objectsize)' | awk '{ s += $1 } END { print s + 0 }')
bundle=$(mktemp)
trap 'rm -f "$bundle"' EXIT
if (( commits > 0 )); then
    git bundle create -q "$bundle" "$base"..HEAD 2>/dev/null
    packed=$(wc -c < "$bundle")
else
    packed=0
fi
echo "commits since $base: $commits"
echo "diffs:  $(mib "$diffs") (limit 256 MiB)"
echo "blobs:  $(mib "$blobs") (added and removed file versions)"
echo "packed: $(mib "$packed") (limit 512 MiB)"
