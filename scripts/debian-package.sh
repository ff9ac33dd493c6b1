# Sourced by the setup scripts that need a package from Debian (chromium, ffmpeg, libusb).
#
#   debian_package WHO PACKAGE
#
# installs PACKAGE with apt-get (as root, or through sudo), updating the package lists only
# when the first try fails; WHO names the caller in the messages. The caller decides whether
# the package is missing.

debian_package() {
  local who=$1 package=$2
  local as_root=()
  [ "$(id -u)" = 0 ] || as_root=(sudo)
  export DEBIAN_FRONTEND=noninteractive
  "${as_root[@]}" apt-get install -y --no-install-recommends "$package" >/dev/null 2>&1 \
    || { "${as_root[@]}" apt-get update >/dev/null && "${as_root[@]}" apt-get install -y --no-install-recommends "$package" >/dev/null; } \
    || { echo "$who: could not install $package (apt-get install $package)" >&2; return 1; }
}
