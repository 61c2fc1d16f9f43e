# shellcheck shell=bash
# debian_mirror CODENAME [SOURCES_LIST] [SOURCES_PARTS_DIR]
#
# Print the archive URI the machine's own apt configuration uses for Debian suite CODENAME (e.g. bookworm):
# deb822 stanzas in SOURCES_PARTS_DIR/*.sources (Types: deb, Suites: CODENAME, not Enabled: no) first, then
# classic one-line entries ("deb [options] URI CODENAME components") in SOURCES_LIST and
# SOURCES_PARTS_DIR/*.list. Defaults: /etc/apt/sources.list and /etc/apt/sources.list.d. Returns 1 and
# prints nothing when no entry names that suite. Sourced by scripts/bootstrap.sh; tested on fixture files
# by tests/test_bootstrap_mirror.py.
debian_mirror() {
  local codename="$1" list="${2:-/etc/apt/sources.list}" parts="${3:-/etc/apt/sources.list.d}" f uri
  for f in "$parts"/*.sources; do
    [ -f "$f" ] || continue
    uri="$(awk -v want="$codename" '
      function flush() {
        if (types ~ /(^| )deb( |$)/ && (" " suites " ") ~ (" " want " ") && tolower(enabled) != "no" && uris != "") {
          split(uris, u, " "); print u[1]; found = 1; exit
        }
        types = suites = uris = enabled = ""; key = ""
      }
      /^[ \t]*#/ { next }
      /^[ \t]*$/ { flush(); next }
      /^[ \t]/ { if (key == "uris") uris = uris " " $0; else if (key == "suites") suites = suites " " $0; next }
      {
        line = $0; i = index(line, ":"); if (!i) next
        key = tolower(substr(line, 1, i - 1)); val = substr(line, i + 1)
        gsub(/^[ \t]+|[ \t]+$/, "", val)
        if (key == "types") types = val; else if (key == "suites") suites = val
        else if (key == "uris") uris = val; else if (key == "enabled") enabled = val
      }
      END { if (!found) flush() }
    ' "$f")"
    uri="$(printf '%s' "$uri" | tr -s ' \t' ' ' | sed 's/^ //')"
    if [ -n "$uri" ]; then printf '%s\n' "${uri%/}"; return 0; fi
  done
  for f in "$list" "$parts"/*.list; do
    [ -f "$f" ] || continue
    uri="$(awk -v want="$codename" '
      /^[ \t]*#/ { next }
      $1 == "deb" {
        i = 2
        if ($i ~ /^\[/) { while (i <= NF && $i !~ /\]$/) i++; i++ }
        if ($(i + 1) == want) { print $i; exit }
      }
    ' "$f")"
    if [ -n "$uri" ]; then printf '%s\n' "${uri%/}"; return 0; fi
  done
  return 1
}
