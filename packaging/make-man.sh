#!/usr/bin/env bash
# Writes the piazza(1) manual page from the program's own --help texts: the top-level help,
# then one section per subcommand (and per sub-subcommand, e.g. `user add`). Run at build
# time; the page ships in the .deb. Usage: make-man.sh PIAZZA_EXECUTABLE OUTPUT.1
set -euo pipefail
exe=$1
out=$2

# Paths of the machine that built the page (the default data folder under $HOME) read as ~.
help_of() { "$exe" "$@" --help 2>&1 | sed -e "s|${HOME:-/nonexistent}|~|g"; }
# roff: a leading dot or apostrophe starts a request, a backslash an escape.
escape() { sed -e 's/\\/\\e/g' -e "s/^\\([.']\\)/\\\\\\&\\1/"; }
subcommands_of() { help_of "$@" | awk '/^Subcommands:/ {on = 1; next} on && NF {print $1}'; }

version=$("$exe" version | head -n 1 | awk '{print $2}')
{
  echo ".TH PIAZZA 1 \"\" \"piazza ${version}\" \"User Commands\""
  echo ".SH NAME"
  echo "piazza \\- collaborative 3D reconstruction from phones: the engine, the hub and the desktop app"
  echo ".SH SYNOPSIS"
  echo ".B piazza"
  echo "[\\fIOPTIONS\\fR] \\fISUBCOMMAND\\fR [\\fIOPTIONS\\fR]"
  echo ".SH DESCRIPTION"
  echo ".nf"
  help_of | escape
  echo ".fi"
  for sub in $(subcommands_of); do
    echo ".SH \"piazza ${sub}\""
    echo ".nf"
    help_of "$sub" | escape
    echo ".fi"
    for subsub in $(subcommands_of "$sub"); do
      echo ".SS \"piazza ${sub} ${subsub}\""
      echo ".nf"
      help_of "$sub" "$subsub" | escape
      echo ".fi"
    done
  done
  echo ".SH FILES"
  echo ".TP"
  echo ".I ~/.local/share/piazza"
  echo "The default data folder: the hub's database (hub.db), images, checkpoints and exports."
  echo ".TP"
  echo ".I /var/lib/piazza"
  echo "The data folder of the piazza-hub.service system unit."
  echo ".SH SEE ALSO"
  echo "The protocol and the architecture are described in /usr/share/doc/piazza."
} >"$out.tmp"
mv "$out.tmp" "$out"
