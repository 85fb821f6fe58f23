#!/usr/bin/env bash
# Product text (README.md, docs/, code, assets) describes the product as it is; the story of its
# development belongs in CHANGELOG.md and commit messages. Fails on words that tell that story:
# numbered sessions or rounds, the people who did the work, issue numbers (the pattern below).
#   tests/docs_history.sh SOURCE_DIR
set -euo pipefail
src="${1:?usage: docs_history.sh SOURCE_DIR}"
cd "$src"
# Written with a bracket in each word so that this file does not match itself. "session" alone is
# a product word (session files, `session new`, a session's audio), so only a number after it, or
# "thi[s] session" meaning the working session (not followed by 's), counts.
pattern="\\bsessio[n]s? [0-9]|\\bround [0-9]|\\bengineer[s]?\\b|\\bth[e] lead\\b|\\bthi[s] session(\$|[^'a-z_])|\\bissu[e] #?[0-9]+|\\bth[e] issue's\\b"
paths=(README.md docs core render app tests tools shaders assets CMakeLists.txt setup.sh .ci)
existing=()
for p in "${paths[@]}"; do [ -e "$p" ] && existing+=("$p"); done
# assets/cmuarctic.data is the CMU ARCTIC prompt list (third-party sentences, some of which name
# the profession the pattern looks for); fixtures are data.
if hits="$(grep -rnIiE "$pattern" "${existing[@]}" \
            --exclude-dir=.git --exclude-dir='build*' --exclude=CHANGELOG.md \
            --exclude=cmuarctic.data --exclude-dir=fixtures)"; then
  printf '%s\n' "$hits"
  echo "docs_history: the lines above tell development history; move it to CHANGELOG.md or a commit message" >&2
  exit 1
fi
echo "docs_history: no development-history words outside CHANGELOG.md"
