"""Make sure an LLVM >= 17 shared library exists for drjit's CPU backend.

Installs Debian's ``libllvm19`` with apt-get when none is found (as root, or via
sudo).  Standard library only: it runs before the virtual environment exists.
"""
import glob
import os
import re
import shutil
import subprocess
import sys


def found():
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur and os.path.isfile(cur):
        return cur
    for p in sorted(glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*")):
        m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(p)) or re.search(r"llvm-(\d+)", p)
        if m and int(m.group(1)) >= 17:
            return p
    return None


def main():
    p = found()
    if p:
        print(f"LLVM for drjit: {p}")
        return 0
    if not shutil.which("apt-get"):
        print("error: drjit needs LLVM >= 17 and apt-get is not available: install libLLVM 17+ and set DRJIT_LIBLLVM_PATH", file=sys.stderr)
        return 2
    sudo = [] if os.geteuid() == 0 else (["sudo"] if shutil.which("sudo") else None)
    if sudo is None:
        print("error: drjit needs the Debian package libllvm19: run 'apt-get install -y libllvm19' as root", file=sys.stderr)
        return 2
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    print("installing libllvm19 (apt-get) for drjit's CPU backend ...")
    subprocess.check_call(sudo + ["apt-get", "update", "-qq"], env=env)
    subprocess.check_call(sudo + ["apt-get", "install", "-y", "-qq", "libllvm19"], env=env)
    p = found()
    if not p:
        print("error: libllvm19 installed but no libLLVM-19 shared library was found", file=sys.stderr)
        return 2
    print(f"LLVM for drjit: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
