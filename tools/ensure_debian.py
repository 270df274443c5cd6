"""Make sure the Debian packages the project needs are installed.

* an LLVM >= 17 shared library for drjit's CPU backend (``libllvm19``);
* ``chromium``, the headless browser the web viewer's tests drive (software WebGL).

Installs what is missing with apt-get (as root, or via sudo).  Standard library only:
it runs before the virtual environment exists.
"""
import glob
import os
import re
import shutil
import subprocess
import sys


def llvm():
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur and os.path.isfile(cur):
        return cur
    for p in sorted(glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*")):
        m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(p)) or re.search(r"llvm-(\d+)", p)
        if m and int(m.group(1)) >= 17:
            return p
    return None


def chromium():
    return shutil.which("chromium")


# (what, how to find it, the Debian package that provides it)
NEEDS = [("LLVM for drjit", llvm, "libllvm19"), ("chromium for the viewer tests", chromium, "chromium")]


def main():
    missing = [(what, find, pkg) for what, find, pkg in NEEDS if not find()]
    if missing:
        pkgs = [pkg for _, _, pkg in missing]
        if not shutil.which("apt-get"):
            print(f"error: install the Debian packages {' '.join(pkgs)} (apt-get is not available here)", file=sys.stderr)
            return 2
        sudo = [] if os.geteuid() == 0 else (["sudo"] if shutil.which("sudo") else None)
        if sudo is None:
            print(f"error: run 'apt-get install -y {' '.join(pkgs)}' as root", file=sys.stderr)
            return 2
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        print(f"installing {' '.join(pkgs)} (apt-get) ...")
        subprocess.check_call(sudo + ["apt-get", "update", "-qq"], env=env)
        subprocess.check_call(sudo + ["apt-get", "install", "-y", "-qq", *pkgs], env=env)
    for what, find, pkg in NEEDS:
        p = find()
        if not p:
            print(f"error: {pkg} installed but {what} was not found", file=sys.stderr)
            return 2
        print(f"{what}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
