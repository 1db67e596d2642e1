#!/bin/bash
# Include-direction check: a file may include headers of its own directory
# and of the layers below it, never one above it (docs/architecture.md draws
# the layers). Exits 1 on an upward include that the allow-list does not
# name, and on an allow-list entry that is no longer needed.
#   scripts/check-layers.sh [ROOT [ALLOW_LIST]]
# ROOT defaults to the repository, ALLOW_LIST to ROOT/scripts/layers-allow.txt.
set -u
root=${1:-$(cd "$(dirname "$0")/.." && pwd)}
allow=${2:-$root/scripts/layers-allow.txt}

# Rank of each layer, bottom first. Equal ranks are peers and may not
# include each other (cli/ and daemon/ are two programs on one library).
declare -A rank=([common]=0 [model]=1 [config]=2 [io]=3 [drivers]=4
	[core]=5 [calib]=6 [cli]=7 [daemon]=7)

declare -A allowed=() used=()
if [ -f "$allow" ]; then
	while read -r file header _; do
		case "$file" in ''|'#'*) continue ;; esac
		allowed["$file $header"]=1
	done <"$allow"
fi

bad=0 found=0
cd "$root" || exit 2
while IFS= read -r -d '' f; do
	f=${f#./}
	layer=${f%%/*}
	[ -n "${rank[$layer]+x}" ] || continue
	while IFS=: read -r line header; do
		target=${header%%/*}
		[ "$target" = "$header" ] && continue          # same-directory include
		[ -n "${rank[$target]+x}" ] || continue        # not a project layer
		[ "$target" = "$layer" ] && continue
		[ "${rank[$target]}" -lt "${rank[$layer]}" ] && continue
		found=$((found + 1))
		if [ -n "${allowed["$f $header"]+x}" ]; then
			used["$f $header"]=1
			continue
		fi
		echo "$f:$line: includes $header: layer $target is not below $layer"
		bad=$((bad + 1))
	done < <(grep -nE '^[[:space:]]*#[[:space:]]*include[[:space:]]*"' "$f" |
		sed -E 's/^([0-9]+):[^"]*"([^"]+)".*/\1:\2/')
done < <(find . \( -path ./tests -o -path './build*' -o -path ./.git \) -prune -o \
	-type f \( -name '*.c' -o -name '*.h' -o -name '*.inc' -o -name '*.cpp' \) -print0 | sort -z)

for k in "${!allowed[@]}"; do
	if [ -z "${used[$k]+x}" ]; then
		echo "${allow#"$root"/}: '$k' no longer includes upward: remove the entry"
		bad=$((bad + 1))
	fi
done
if [ "$bad" -gt 0 ]; then
	echo "check-layers: $bad problem(s) ($found upward include(s), ${#used[@]} allow-listed)"
	exit 1
fi
echo "check-layers: ok (${#used[@]} allow-listed upward include(s))"
