#!/usr/bin/env bash
# The .deb a surveyor installs, installed into a folder and used as the service would:
#   1. cpack makes the package from the build folder;
#   2. its control data names Debian packages for every library (dpkg-shlibdeps), the
#      maintainer scripts and the conffile;
#   3. every file a user needs is in it (program, web pages, unit, options file, desktop
#      entry, icon, manual page) and systemd accepts the unit;
#   4. the package is unpacked into a clean folder (dpkg-deb -x, no root needed), an account
#      is made with the unpacked program, the unit's own ExecStart line (its variables
#      expanded as systemd would, paths moved into the folder) starts a hub over TLS, and a
#      phone client pinned to its fingerprint streams a synthetic capture into it;
#   5. the frames register into one model, SIGTERM stops the hub cleanly and its log holds
#      no error.
# Usage: deb_install_test.sh BUILD_DIR WORK_DIR
set -euo pipefail
build=$(cd "$1" && pwd)
work=$2
rm -rf "$work"
mkdir -p "$work"
work=$(cd "$work" && pwd)
hub_pid=
cleanup() { if [[ -n "$hub_pid" ]]; then kill "$hub_pid" 2>/dev/null || true; fi; }
trap cleanup EXIT
fail() { echo "deb_install_test: FAILED: $*" >&2; exit 1; }
step() { echo "deb_install_test: $*"; }

step "packaging"
(cd "$work" && cpack -G DEB --config "$build/CPackConfig.cmake" -B "$work/out" >cpack.log 2>&1) ||
  { cat "$work/cpack.log"; fail "cpack"; }
deb=$(ls "$work"/out/piazza_*.deb)
[[ -f "$deb" ]] || fail "no .deb in $work/out"
step "$(basename "$deb"): $(du -h "$deb" | cut -f1)"

info=$(dpkg-deb --info "$deb")
depends=$(dpkg-deb --field "$deb" Depends)
for needed in adduser libopencv-core libqt6widgets libvtk libpcl-common libsqlite3 libsodium libssl; do
  grep -q "$needed" <<<"$depends" || fail "Depends lacks $needed: $depends"
done
for script in postinst prerm postrm conffiles; do
  grep -q " $script" <<<"$info" || fail "control has no $script"
done
dpkg-deb --ctrl-tarfile "$deb" | tar -xO ./conffiles | grep -qx /etc/default/piazza-hub ||
  fail "/etc/default/piazza-hub is not a conffile"

contents=$(dpkg-deb --contents "$deb" | awk '{print $6}')
for file in ./usr/bin/piazza ./usr/lib/systemd/system/piazza-hub.service \
  ./etc/default/piazza-hub ./usr/share/applications/piazza.desktop \
  ./usr/share/icons/hicolor/scalable/apps/piazza.svg ./usr/share/man/man1/piazza.1.gz \
  ./usr/share/piazza/web/capture.html ./usr/share/piazza/web/viewer.html \
  ./usr/share/doc/piazza/protocol.md ./usr/lib/piazza/libpiazza_gui.so \
  ./usr/lib/piazza/libpiazza_video.so; do
  grep -qx "$file" <<<"$contents" || fail "$file is not in the package"
done

root="$work/root"
dpkg-deb -x "$deb" "$root"
unit="$root/usr/lib/systemd/system/piazza-hub.service"
piazza="$root/usr/bin/piazza"
if readelf -S "$piazza" | grep -q "\.debug_info"; then fail "the packaged program is not stripped"; fi
"$piazza" version | grep -q "^piazza " || fail "the unpacked program does not run"
zcat "$root/usr/share/man/man1/piazza.1.gz" | grep -q '^.SH "piazza serve"' ||
  fail "the manual page has no section for serve"
if zcat "$root/usr/share/man/man1/piazza.1.gz" | grep -q "$HOME/"; then
  fail "the manual page names the build machine's home folder"
fi
if command -v desktop-file-validate >/dev/null; then
  desktop-file-validate "$root/usr/share/applications/piazza.desktop"
fi
for option in NoNewPrivileges=yes ProtectSystem=strict User=piazza StateDirectory=piazza \
  Restart=on-failure; do
  grep -qx "$option" "$unit" || fail "the unit lacks $option"
done
if command -v systemd-analyze >/dev/null; then
  # The unit's program must exist where the unit says: verify a copy pointing into the folder.
  sed -e "s|^ExecStart=/usr/bin/piazza|ExecStart=$piazza|" "$unit" >"$work/piazza-hub.service"
  systemd-analyze verify --man=no "$work/piazza-hub.service" 2>"$work/verify.log" || true
  if grep -v -e "Cannot add dependency job" -e "Failed to connect" -e "not running" \
    -e "Refusing" -e "System has not been booted" "$work/verify.log" | grep -qi "piazza-hub"; then
    cat "$work/verify.log"
    fail "systemd-analyze does not accept the unit"
  fi
fi

step "starting the unit's command line from the unpacked folder"
data="$work/var/lib/piazza"
mkdir -p "$data"
chmod 0700 "$data"
echo "surveyor-password" >"$work/password"
"$piazza" user add --data "$data" --name surveyor --password-file "$work/password" \
  >"$work/user.log" 2>&1 || { cat "$work/user.log"; fail "user add"; }
exec_start=$(sed -n 's/^ExecStart=//p' "$unit")
# systemd's Environment= gives the default options; a test port replaces the listen address,
# as /etc/default/piazza-hub would.
grep -q '^Environment=PIAZZA_HUB_OPTIONS=' "$unit" || fail "the unit sets no PIAZZA_HUB_OPTIONS"
PIAZZA_HUB_OPTIONS="--listen=127.0.0.1:0"
read -r -a command <<<"$exec_start"
expanded=()
for word in "${command[@]}"; do
  case "$word" in
    '$PIAZZA_HUB_OPTIONS') read -r -a options <<<"$PIAZZA_HUB_OPTIONS"; expanded+=("${options[@]}") ;;
    /usr/bin/piazza) expanded+=("$piazza") ;;
    /var/lib/piazza) expanded+=("$data") ;;
    *) expanded+=("$word") ;;
  esac
done
step "${expanded[*]}"
[[ "${expanded[0]}" == "$piazza" ]] || fail "ExecStart does not start /usr/bin/piazza"
"${expanded[@]}" >"$work/hub.log" 2>&1 &
hub_pid=$!
url=
for _ in $(seq 1 300); do
  url=$(sed -n 's/.*hub listening on \(https:[^ ]*\).*/\1/p' "$work/hub.log" | head -n 1)
  [[ -n "$url" ]] && break
  kill -0 "$hub_pid" 2>/dev/null || { cat "$work/hub.log"; fail "the hub exited"; }
  sleep 0.2
done
[[ -n "$url" ]] || { cat "$work/hub.log"; fail "the hub did not start listening"; }
fingerprint=$(grep -o '[0-9A-F]\{2\}\(:[0-9A-F]\{2\}\)\{31\}' "$work/hub.log" | head -n 1)
[[ -n "$fingerprint" ]] || { cat "$work/hub.log"; fail "the hub printed no fingerprint"; }
step "hub at $url, fingerprint $fingerprint"
[[ "$(stat -c %a "$data")" == 700 ]] || fail "the data folder is $(stat -c %a "$data"), not 700"

step "a phone streams a synthetic capture"
# --video: the unpacked program loads its video module from ../lib/piazza.
"$piazza" synth --output "$work/scene" --preset object --devices 1 --frames 16 --arc 120 \
  --no-depth --video >"$work/synth.log" 2>&1 || { cat "$work/synth.log"; fail "synth"; }
[[ -s "$work/scene/videos/phone1.avi" ]] || fail "synth --video wrote no video"
readelf --dyn-syms -W "$root/usr/lib/piazza/libpiazza_gui.so" | grep -q " piazza_run_gui$" ||
  fail "the desktop module exports no piazza_run_gui"
images=$(find "$work/scene" -type d -name images | head -n 1)
phone_images=$(find "$images" -mindepth 1 -maxdepth 1 -type d | head -n 1)
[[ -n "$phone_images" ]] || phone_images=$images
"$piazza" phone --hub "$url" --fingerprint "$fingerprint" --user surveyor \
  --password-file "$work/password" --job "installed" --device "Acme Phone 1" \
  --images "$phone_images" --wait-seconds 300 >"$work/phone.log" 2>&1 ||
  { tail -n 30 "$work/phone.log"; tail -n 30 "$work/hub.log"; fail "the phone client"; }
tail -n 3 "$work/phone.log"
summary=$(grep -o 'registered [0-9]\+ of [0-9]\+' "$work/phone.log" | tail -n 1)
[[ -n "$summary" ]] || { tail -n 30 "$work/phone.log"; fail "the phone printed no summary"; }
registered=$(awk '{print $2}' <<<"$summary")
sent=$(awk '{print $4}' <<<"$summary")
step "$summary"
((sent == 16)) || fail "sent $sent frames, not 16"
((registered >= 14)) || fail "only $registered of $sent frames registered"

step "stopping the hub as systemd does (SIGTERM)"
kill -TERM "$hub_pid"
status=0
wait "$hub_pid" || status=$?
hub_pid=
((status == 0)) || { tail -n 30 "$work/hub.log"; fail "the hub exited with $status"; }
if grep -q "\[error\]" "$work/hub.log"; then
  grep "\[error\]" "$work/hub.log"
  fail "the hub logged errors"
fi
step "passed"
