"""Run the vcan pytest suite inside a throwaway QEMU VM whose kernel has SocketCAN.

Why: the development and CI machines' kernel has no CAN (socket(AF_CAN) fails with
errno 97, no /lib/modules), so the suite boots Debian's own kernel under QEMU/TCG, gives
it the host's whole / over 9p (read-only, with a RAM overlay inside the guest), brings
vcan0 up and runs the host's own venv and checkout there (README "The vcan suite").

Usage (normally through tests/vcan/run-suite.sh):
    python tests/vcan/vm/harness.py run [--timeout S] -- [pytest args, e.g. -k smoke]
    python tests/vcan/vm/harness.py build          # only build/cache the initramfs

Cached under <checkout>/.vm/ (gitignored): the initramfs (busybox + modules, keyed by
kernel version and content hash), the uncompressed PVH kernel, and the last runs'
results (runs/<stamp>/: guest-cmd.sh, console.log, pytest.log, junit.xml, status).

Environment: CI=true makes a missing prerequisite a failure; VCAN_VM_TIMEOUT (s,
default 900); VCAN_VM_NO_INSTALL=1 never calls apt-get; VCAN_VM_QEMU overrides the
qemu binary; VCAN_VM_KEEP_RUNS (default 5) result directories kept; every EHSS_*
variable is passed into the guest.

Exit status: pytest's own status from inside the guest (5 = nothing collected is a
failure like any non-zero), 70 when the guest setup failed, 124 on timeout, 1 when the
VM gave no status; 0 or 1 (CI) after "vcan suite: SKIPPED: <reason>".
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import lzma
import os
import re
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
CHECKOUT = HERE.parents[2]  # tests/vcan/vm -> checkout root, wherever it lives
INIT_SCRIPT = HERE / "init.sh"

# Debian packages that provide everything the VM needs (names from the notes).
DEB_PACKAGES = ("qemu-system-x86", "linux-image-amd64", "busybox-static", "can-utils")

# Modules the guest needs; their dependencies are resolved from modules.dep.
# virtio_pci + 9pnet_virtio + 9p: the host's / over 9p; overlay: writable RAM layer;
# can_raw (candump/cansend, python-can), can_bcm (python-can periodic send), vcan.
ROOT_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "overlay", "can_raw", "can_bcm", "vcan")

GUEST_SETUP_FAILED = 70  # EX_SOFTWARE: the guest could not bring up its root or vcan0
TIMEOUT_STATUS = 124  # same as timeout(1)
NO_STATUS = 1

RESULTS_MOUNT = "/run/ehss-results"  # where the guest sees the per-run results dir
GUEST_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"

_MARK = "EHSS_VCAN: "
_STATUS_RE = re.compile(r"EHSS_VCAN_STATUS=(\d+)")


class HarnessError(RuntimeError):
    """A prerequisite is missing or unusable; the message names it exactly."""


# --------------------------------------------------------------------------- modules


def module_name(path: str) -> str:
    """Kernel module name of a .ko path: 'kernel/net/can/can-raw.ko' -> 'can_raw'."""
    base = path.rsplit("/", 1)[-1]
    for suffix in (".ko.xz", ".ko.gz", ".ko.zst", ".ko"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    return base.replace("-", "_")


def parse_modules_dep(text: str) -> tuple[dict[str, str], dict[str, list[str]]]:
    """Parse modules.dep into (name -> relative .ko path, name -> dependency names)."""
    paths: dict[str, str] = {}
    deps: dict[str, list[str]] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        if ":" not in line:
            raise ValueError(f"modules.dep line {lineno}: no ':' in {line!r}")
        target, _, rest = line.partition(":")
        name = module_name(target)
        paths[name] = target.strip()
        deps[name] = [module_name(d) for d in rest.split()]
    return paths, deps


def resolve_order(deps: Mapping[str, Sequence[str]], roots: Iterable[str]) -> list[str]:
    """Load order: every module after all its dependencies, each module once.

    Depth-first post-order over the dependency graph; raises on an unknown module or a
    dependency cycle (insmod would fail with unknown symbols in either case).
    """
    order: list[str] = []
    done: set[str] = set()
    active: list[str] = []

    def visit(name: str) -> None:
        if name in done:
            return
        if name in active:
            cycle = " -> ".join([*active[active.index(name) :], name])
            raise ValueError(f"module dependency cycle: {cycle}")
        if name not in deps:
            needed_by = f" (needed by {active[-1]})" if active else ""
            raise ValueError(f"module {name} not in modules.dep{needed_by}")
        active.append(name)
        for dep in deps[name]:
            visit(dep)
        active.pop()
        done.add(name)
        order.append(name)

    for root in roots:
        visit(root.replace("-", "_"))
    return order


def read_module(path: Path) -> bytes:
    """The uncompressed .ko bytes (busybox insmod loads plain ELF only)."""
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    if path.name.endswith(".zst"):
        zstd = shutil.which("zstd")
        if zstd is None:
            raise HarnessError(f"{path} is zstd-compressed and no zstd binary is installed")
        return subprocess.run([zstd, "-dc", str(path)], check=True, capture_output=True).stdout
    return data


# ---------------------------------------------------------------------- kernel, ELF


def _version_key(version: str) -> list[tuple[int, int | str]]:
    """Natural sort key: '6.10.0-1' sorts after '6.9.2-3'."""
    return [(0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", version) if p]


def pick_kernel(boot_dir: Path, modules_root: Path) -> tuple[str, Path]:
    """Newest /boot/vmlinuz-<v> whose modules tree has modules.dep: (version, image)."""
    candidates = []
    for image in boot_dir.glob("vmlinuz-*"):
        version = image.name[len("vmlinuz-") :]
        if (modules_root / version / "modules.dep").is_file():
            candidates.append((version, image))
    if not candidates:
        raise HarnessError(
            f"no kernel: no {boot_dir}/vmlinuz-* with {modules_root}/<version>/modules.dep "
            "(Debian package linux-image-amd64)"
        )
    return max(candidates, key=lambda c: _version_key(c[0]))


def is_static_elf(path: Path) -> bool:
    """True for an ELF executable without a PT_INTERP program header (static link)."""
    with open(path, "rb") as f:
        head = f.read(64)
        if len(head) < 64 or head[:4] != b"\x7fELF":
            return False
        if head[4] != 2:  # only 64-bit ELF matters here (x86_64 guest)
            return False
        endian = "<" if head[5] == 1 else ">"
        (phoff,) = struct.unpack_from(endian + "Q", head, 0x20)
        phentsize, phnum = struct.unpack_from(endian + "HH", head, 0x36)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
    for i in range(phnum):
        (p_type,) = struct.unpack_from(endian + "I", table, i * phentsize)
        if p_type == 3:  # PT_INTERP: needs a dynamic loader
            return False
    return True


# ------------------------------------------------------------------------- initramfs


@dataclass
class CpioWriter:
    """Minimal 'newc' cpio archive (what the kernel unpacks as initramfs).

    Written in Python so no cpio binary and no root (for /dev/console) are needed;
    mtime 0 keeps the archive byte-identical for identical inputs.
    """

    chunks: list[bytes] = field(default_factory=list)
    _ino: int = 300000

    def _entry(
        self, name: str, mode: int, data: bytes = b"", rdev: tuple[int, int] = (0, 0)
    ) -> None:
        self._ino += 1
        encoded = name.encode() + b"\0"
        fields = (
            self._ino,
            mode,
            0,
            0,
            2 if mode & 0o040000 else 1,
            0,
            len(data),
            0,
            0,
            rdev[0],
            rdev[1],
            len(encoded),
            0,
        )
        header = b"070701" + b"".join(b"%08X" % v for v in fields)
        self.chunks.append(header + encoded + b"\0" * (-(len(header) + len(encoded)) % 4))
        self.chunks.append(data + b"\0" * (-len(data) % 4))

    def directory(self, name: str, perm: int = 0o755) -> None:
        self._entry(name, 0o040000 | perm)

    def file(self, name: str, data: bytes, perm: int = 0o644) -> None:
        self._entry(name, 0o100000 | perm, data)

    def symlink(self, name: str, target: str) -> None:
        self._entry(name, 0o120777, target.encode())

    def char_device(self, name: str, major: int, minor: int, perm: int = 0o600) -> None:
        self._entry(name, 0o020000 | perm, rdev=(major, minor))

    def finish(self) -> bytes:
        self._ino = 0
        self._entry("TRAILER!!!", 0)
        return b"".join(self.chunks)


def initramfs_key(
    kernel_version: str, init_text: bytes, order: Sequence[str], busybox: bytes
) -> str:
    """Cache key: kernel version plus a hash of everything packed into the image."""
    h = hashlib.sha256(init_text)
    h.update("\n".join(order).encode())
    h.update(hashlib.sha256(busybox).digest())
    return f"{kernel_version}-{h.hexdigest()[:12]}"


def build_initramfs(
    kernel_version: str, modules_root: Path, busybox: Path, cache_dir: Path
) -> Path:
    """Build (or reuse from cache_dir) the initramfs for kernel_version; return its path."""
    moddir = modules_root / kernel_version
    paths, deps = parse_modules_dep((moddir / "modules.dep").read_text())
    try:
        order = resolve_order(deps, ROOT_MODULES)
    except ValueError as exc:
        raise HarnessError(f"kernel {kernel_version}: {exc}") from exc
    init_text = INIT_SCRIPT.read_bytes()
    busybox_bytes = busybox.read_bytes()
    out = (
        cache_dir
        / f"initramfs-{initramfs_key(kernel_version, init_text, order, busybox_bytes)}.cpio"
    )
    if out.is_file():
        return out
    cpio = CpioWriter()
    for d in ("bin", "dev", "lib", "lib/modules", "proc", "sys", "lower", "rw", "newroot"):
        cpio.directory(d)
    cpio.char_device("dev/console", 5, 1)  # the kernel opens it before /init runs
    cpio.file("bin/busybox", busybox_bytes, 0o755)
    cpio.symlink("bin/sh", "busybox")
    cpio.file("init", init_text, 0o755)
    cpio.file("modules.order", ("\n".join(order) + "\n").encode())
    for name in order:
        cpio.file(f"lib/modules/{name}.ko", read_module(moddir / paths[name]))
    cache_dir.mkdir(parents=True, exist_ok=True)
    for old in cache_dir.glob(f"initramfs-{kernel_version}-*.cpio"):
        old.unlink(missing_ok=True)  # stale images of this kernel
    tmp = out.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(cpio.finish())
    os.replace(tmp, out)  # atomic: a concurrent run sees a whole image or none
    return out


# -------------------------------------------------------------------- kernel image


def has_pvh_note(elf: bytes) -> bool:
    """True when a 64-bit ELF kernel has the Xen PVH entry note QEMU boots it through."""
    if elf[:4] != b"\x7fELF" or elf[4] != 2 or elf[5] != 1:
        return False
    (phoff,) = struct.unpack_from("<Q", elf, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", elf, 0x36)
    for i in range(phnum):
        p_type, _, p_offset, _, _, p_filesz = struct.unpack_from(
            "<IIQQQQ", elf, phoff + i * phentsize
        )
        if p_type != 4:  # PT_NOTE
            continue
        pos, end = p_offset, p_offset + p_filesz
        while pos + 12 <= end:
            namesz, descsz, n_type = struct.unpack_from("<III", elf, pos)
            name = elf[pos + 12 : pos + 12 + namesz]
            if name == b"Xen\0" and n_type == 18:  # XEN_ELFNOTE_PHYS32_ENTRY
                return True
            pos += 12 + (namesz + 3) // 4 * 4 + (descsz + 3) // 4 * 4
    return False


def extract_vmlinux(bzimage: bytes) -> bytes | None:
    """The uncompressed ELF inside a bzImage (xz or gzip payload), if it boots via PVH.

    Why: under TCG the kernel's own xz decompression takes about 5 s of the boot;
    QEMU loads an uncompressed ELF with a PVH note directly (measured 9.3 s -> 4.1 s
    to the guest's root being ready).
    """
    for magic, decompress in (
        (b"\xfd7zXZ\x00", lambda d: lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(d)),
        (b"\x1f\x8b\x08\x00", lambda d: zlib.decompressobj(31).decompress(d)),
    ):
        at = bzimage.find(magic)
        while at >= 0:
            try:
                elf = decompress(bzimage[at:])
            except (lzma.LZMAError, zlib.error):
                elf = b""
            if has_pvh_note(elf):
                return elf
            at = bzimage.find(magic, at + 1)
    return None


def boot_image(image: Path, version: str, cache_dir: Path) -> Path:
    """Cached uncompressed PVH kernel for `image`, or `image` itself when none can be made."""
    st = image.stat()
    key = hashlib.sha256(f"{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:12]
    out = cache_dir / f"vmlinux-{version}-{key}"
    if out.is_file():
        return out
    elf = extract_vmlinux(image.read_bytes())
    if elf is None:
        return image
    cache_dir.mkdir(parents=True, exist_ok=True)
    for old in cache_dir.glob(f"vmlinux-{version}-*"):
        old.unlink(missing_ok=True)
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    tmp.write_bytes(elf)
    os.replace(tmp, out)
    return out


# ----------------------------------------------------------------------- qemu, guest


def qemu_escape(value: str) -> str:
    """QEMU option values escape ',' as ',,'."""
    return value.replace(",", ",,")


def qemu_command(
    qemu: str, kernel: Path, initrd: Path, results_dir: Path, smp: int = 2, memory_mb: int = 1024
) -> list[str]:
    """QEMU command line: TCG (a KVM boot hung here), no network at all, serial console.

    `-cpu max`: the default qemu64 model lacks SSE4.2/POPCNT, and the host's numpy
    (x86-64-v2 baseline) dies with "Illegal instruction" on it.
    """
    share = "security_model=passthrough,multidevs=remap"
    return [
        qemu,
        "-accel",
        "tcg",
        "-cpu",
        "max",
        "-smp",
        str(smp),
        "-m",
        str(memory_mb),
        "-nographic",
        "-no-reboot",
        "-nic",
        "none",
        "-kernel",
        str(kernel),
        "-initrd",
        str(initrd),
        "-append",
        "console=ttyS0 quiet loglevel=3 panic=-1 rdinit=/init",
        "-virtfs",
        f"local,path=/,mount_tag=host,{share},id=host0,readonly=on",
        "-virtfs",
        f"local,path={qemu_escape(str(results_dir))},mount_tag=results,{share},id=res0",
    ]


def guest_script(
    checkout: Path,
    pytest_args: Sequence[str],
    ci: bool,
    passthrough: Mapping[str, str] | None = None,
) -> str:
    """Bash script run inside the guest's chroot (the host's tree with a RAM overlay).

    `passthrough`: host variables handed to the guest (run_vm passes every EHSS_*).
    """
    venv_bin = checkout / ".venv" / "bin"
    py = venv_bin / "python"
    pytest_cmd = shlex.join(
        [
            str(py),
            "-m",
            "pytest",
            "-m",
            "vcan",
            "tests/vcan",
            "-ra",
            # Loading the hypothesis plugin costs ~15 s of emulated CPU; @given still works.
            "-p",
            "no:hypothesispytest",
            f"--junitxml={RESULTS_MOUNT}/junit.xml",
            *pytest_args,
        ]
    )
    env = {
        **(passthrough or {}),
        # The venv first, as if activated: `ehss-rt` and friends are found by name.
        "PATH": f"{venv_bin}:{GUEST_PATH}",
        "VIRTUAL_ENV": str(checkout / ".venv"),
        "HOME": "/root",
        "LANG": "C.UTF-8",
        "TERM": "dumb",
        "TMPDIR": "/tmp",
        "PYTHONUNBUFFERED": "1",
        # No PYTHONDONTWRITEBYTECODE: .pyc files go to the RAM overlay, so every process
        # the tests start reuses them instead of compiling the modules again under TCG.
        # Inside the VM vcan0 must exist: conftest turns "no vcan0" into a failure.
        "EHSS_VCAN_REQUIRED": "1",
        "EHSS_VCAN_VM": "1",
        "CI": "true" if ci else "",
        # The laws as plain Python (ehss_rt/jit.py): numba would compile every kernel
        # again under TCG (the host's cache is for another CPU), and that took the
        # rig-emulator past its 120 s start-up (measured); the same source, checked
        # against the compiled one on the host (tests/unit/test_kernels.py)
        "EHSS_RT_NO_JIT": "1",
    }
    exports = "\n".join(f"export {k}={shlex.quote(v)}" for k, v in env.items())
    r = RESULTS_MOUNT
    return f"""#!/bin/bash
# Generated by tests/vcan/vm/harness.py for one VM run; runs chrooted in the guest.
set -u
{exports}
say() {{ echo "EHSS_VCAN: $*"; }}
setup_failed() {{
    say "GUEST-SETUP-FAILED $*"; echo {GUEST_SETUP_FAILED} > {r}/status; exit {GUEST_SETUP_FAILED}
}}
ip link set lo up || setup_failed "ip link set lo up"
ip link add dev vcan0 type vcan || setup_failed "ip link add dev vcan0 type vcan"
ip link set up vcan0 || setup_failed "ip link set up vcan0"
say VCAN-READY
cd {shlex.quote(str(checkout))} || setup_failed "cd {shlex.quote(str(checkout))}"
{pytest_cmd} 2>&1 | tee {r}/pytest.log
rc=${{PIPESTATUS[0]}}
echo "$rc" > {r}/status
sync
say "PYTEST-DONE $rc"
exit "$rc"
"""


# -------------------------------------------------------------------------- results


def parse_status(status_text: str | None, console_text: str) -> int | None:
    """Guest exit status: the status file first, else the last console marker."""
    if status_text is not None and status_text.strip().isdigit():
        return int(status_text.strip())
    found = _STATUS_RE.findall(console_text)
    return int(found[-1]) if found else None


def junit_summary(xml_text: str) -> dict[str, int]:
    """Totals from a pytest junit xml: tests, failures, errors, skipped, passed."""
    root = ET.fromstring(xml_text)
    suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
    totals = {
        k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")
    }
    totals["passed"] = totals["tests"] - totals["failures"] - totals["errors"] - totals["skipped"]
    return totals


def skip_exit_code(ci: bool) -> int:
    """A suite that could not run: fine on a laptop, a failure in CI (must run for real)."""
    return 1 if ci else 0


def is_ci(env: Mapping[str, str]) -> bool:
    return env.get("CI", "").strip().lower() in ("1", "true", "yes")


# -------------------------------------------------------------------- prerequisites


@dataclass
class Prereqs:
    qemu: str
    kernel_version: str
    kernel: Path
    busybox: Path


def find_busybox() -> Path | None:
    for candidate in ("/bin/busybox", "/usr/bin/busybox", "/usr/lib/initramfs-tools/bin/busybox"):
        p = Path(candidate)
        if p.is_file() and is_static_elf(p):
            return p
    return None


def missing_prereqs(env: Mapping[str, str]) -> list[tuple[str, str]]:
    """(what is missing, Debian package) for every absent piece the VM needs."""
    missing = []
    if shutil.which(env.get("VCAN_VM_QEMU", "qemu-system-x86_64")) is None:
        missing.append(
            (env.get("VCAN_VM_QEMU", "qemu-system-x86_64") + " not found", "qemu-system-x86")
        )
    try:
        pick_kernel(Path("/boot"), Path("/usr/lib/modules"))
    except HarnessError as exc:
        missing.append((str(exc), "linux-image-amd64"))
    if find_busybox() is None:
        missing.append(("no statically linked busybox", "busybox-static"))
    if shutil.which("candump") is None or shutil.which("cansend") is None:
        missing.append(("candump/cansend not found", "can-utils"))
    return missing


def install_packages(packages: Sequence[str]) -> None:
    """apt-get update once, then install only what is missing (root only)."""
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    print(f"vcan suite: installing {' '.join(packages)} (apt-get)", flush=True)
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env)
    subprocess.run(
        ["apt-get", "install", "-y", "-q", "--no-install-recommends", *packages],
        check=True,
        env=env,
    )


def ensure_prereqs(env: Mapping[str, str]) -> Prereqs:
    missing = missing_prereqs(env)
    if (
        missing
        and os.geteuid() == 0
        and env.get("VCAN_VM_NO_INSTALL") != "1"
        and shutil.which("apt-get")
    ):
        try:
            install_packages(sorted({pkg for _, pkg in missing}))
        except subprocess.CalledProcessError as exc:
            raise HarnessError(
                f"apt-get failed ({exc}); missing: " + "; ".join(m for m, _ in missing)
            ) from exc
        missing = missing_prereqs(env)
    if missing:
        pkgs = " ".join(sorted({pkg for _, pkg in missing}))
        raise HarnessError(
            "; ".join(m for m, _ in missing) + f" (install the Debian packages: {pkgs})"
        )
    if not os.access(CHECKOUT / ".venv" / "bin" / "python", os.X_OK):
        raise HarnessError(f"no project venv: {CHECKOUT}/.venv/bin/python (run `make venv`)")
    qemu = shutil.which(env.get("VCAN_VM_QEMU", "qemu-system-x86_64"))
    version, image = pick_kernel(Path("/boot"), Path("/usr/lib/modules"))
    busybox = find_busybox()
    assert qemu is not None and busybox is not None  # checked by missing_prereqs
    return Prereqs(qemu, version, image, busybox)


# ------------------------------------------------------------------------------ run


def new_run_dir(base: Path, keep: int) -> Path:
    base.mkdir(parents=True, exist_ok=True)
    old = sorted(p for p in base.iterdir() if p.is_dir())
    for p in old[: max(0, len(old) - keep + 1)]:
        shutil.rmtree(p, ignore_errors=True)
    run = base / (time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-{os.getpid()}")
    run.mkdir()
    return run


def run_vm(pytest_args: Sequence[str], timeout_s: float, env: Mapping[str, str]) -> int:
    ci = is_ci(env)
    try:
        pre = ensure_prereqs(env)
        vm_dir = CHECKOUT / ".vm"
        t_build = time.monotonic()
        initrd = build_initramfs(pre.kernel_version, Path("/usr/lib/modules"), pre.busybox, vm_dir)
        kernel = boot_image(pre.kernel, pre.kernel_version, vm_dir)
        build_s = time.monotonic() - t_build
    except HarnessError as exc:
        print(f"vcan suite: SKIPPED: {exc}", flush=True)
        return skip_exit_code(ci)

    passthrough = {k: v for k, v in env.items() if k.startswith("EHSS_")}
    run_dir = new_run_dir(vm_dir / "runs", int(env.get("VCAN_VM_KEEP_RUNS", "5")))
    (run_dir / "guest-cmd.sh").write_text(guest_script(CHECKOUT, pytest_args, ci, passthrough))
    cmd = qemu_command(pre.qemu, kernel, initrd, run_dir)
    print(
        f"vcan suite: booting kernel {pre.kernel_version} under QEMU/TCG "
        f"({kernel.name}, {initrd.name}: {build_s:.1f} s to build/find; results in {run_dir})",
        flush=True,
    )
    (run_dir / "qemu-cmd.txt").write_text(shlex.join(cmd) + "\n")

    t0 = time.monotonic()
    marks: dict[str, float] = {}
    console: list[str] = []
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )

    def pump() -> None:
        # Stream the serial console live (the guest's pytest output is teed to it).
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode(errors="replace").rstrip("\r\n")
            console.append(line)
            at = line.find(_MARK)  # may follow the BIOS's terminal escapes
            if at >= 0:
                word = line[at + len(_MARK) :].split(" ", 1)[0]
                marks.setdefault(word, time.monotonic() - t0)
                print(f"[vm {marks[word]:6.1f} s] {line[at:]}", flush=True)
            else:
                print(line, flush=True)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    timed_out = False

    def on_term(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)  # unwinds to the finally below

    signal.signal(signal.SIGTERM, on_term)  # a CI job timeout must not orphan qemu
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        timed_out = True
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    total_s = time.monotonic() - t0
    console_text = "\n".join(console)
    (run_dir / "console.log").write_text(console_text + "\n")

    if timed_out:
        print(
            f"vcan suite: FAILED: VM timed out after {timeout_s:.0f} s (VCAN_VM_TIMEOUT); "
            f"console in {run_dir}/console.log",
            flush=True,
        )
        return TIMEOUT_STATUS
    status_file = run_dir / "status"
    status = parse_status(status_file.read_text() if status_file.exists() else None, console_text)
    boot = marks.get("VCAN-READY")
    done = marks.get("PYTEST-DONE")
    timing = f"VM boot to vcan0 up {boot:.1f} s, " if boot is not None else ""
    if boot is not None and done is not None:
        timing += f"pytest {done - boot:.1f} s, "
    timing += f"total {total_s:.1f} s wall (qemu exit {proc.returncode})"
    junit = run_dir / "junit.xml"
    counts = ""
    if junit.exists():
        try:
            s = junit_summary(junit.read_text())
            counts = (
                f"{s['passed']} passed, {s['failures']} failed, {s['errors']} errors, "
                f"{s['skipped']} skipped; "
            )
        except ET.ParseError as exc:
            counts = f"unreadable junit xml ({exc}); "
    if status is None:
        tail = "\n".join(console[-30:])
        print(
            f"vcan suite: FAILED: the VM gave no exit status ({timing}); last console lines:\n"
            f"{tail}",
            flush=True,
        )
        return NO_STATUS
    verdict = "passed" if status == 0 else "FAILED"
    if status == 5:
        verdict = "FAILED (pytest exit 5: no tests collected)"
    elif status == GUEST_SETUP_FAILED:
        verdict = "FAILED (guest setup failed, see the GUEST-SETUP-FAILED line above)"
    print(f"vcan suite: {verdict}: exit {status}; {counts}{timing}", flush=True)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="boot the VM and run pytest -m vcan tests/vcan there")
    run.add_argument(
        "--timeout",
        type=float,
        default=float(os.environ.get("VCAN_VM_TIMEOUT", "900")),
        help="seconds before the VM is killed (default 900, env VCAN_VM_TIMEOUT)",
    )
    run.add_argument("pytest_args", nargs=argparse.REMAINDER, help="extra pytest arguments")
    sub.add_parser("build", help="only build (or find cached) the initramfs")
    args = ap.parse_args(argv)
    if args.cmd == "build":
        try:
            pre = ensure_prereqs(os.environ)
            print(
                build_initramfs(
                    pre.kernel_version, Path("/usr/lib/modules"), pre.busybox, CHECKOUT / ".vm"
                )
            )
        except HarnessError as exc:
            print(f"vcan suite: cannot build: {exc}", file=sys.stderr)
            return 1
        return 0
    extra = list(args.pytest_args)
    if extra[:1] == ["--"]:
        extra = extra[1:]
    return run_vm(extra, args.timeout, os.environ)


if __name__ == "__main__":
    sys.exit(main())
