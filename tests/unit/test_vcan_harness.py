"""Host-side tests of the vcan VM harness's pure parts (tests/vcan/vm/harness.py).

No VM is booted here: module-order resolution, kernel choice, the static-ELF check,
the cpio writer (read back by busybox's cpio), the QEMU and guest command lines,
result parsing, and the run-suite.sh skip path and skip reasons as real subprocesses.
"""

from __future__ import annotations

import gzip
import importlib.util
import lzma
import os
import shlex
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RUN_SUITE = REPO / "tests" / "vcan" / "run-suite.sh"


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve their module through sys.modules
    spec.loader.exec_module(mod)
    return mod


harness = _load("vcan_vm_harness", REPO / "tests" / "vcan" / "vm" / "harness.py")
vcan_conftest = _load("vcan_conftest_under_test", REPO / "tests" / "vcan" / "conftest.py")

# The dependency lines of Debian's 6.1 kernel for the modules the notes list.
MODULES_DEP = """\
kernel/drivers/virtio/virtio_ring.ko:
kernel/drivers/virtio/virtio.ko: kernel/drivers/virtio/virtio_ring.ko
kernel/drivers/virtio/virtio_pci_legacy_dev.ko:
kernel/drivers/virtio/virtio_pci_modern_dev.ko:
kernel/drivers/virtio/virtio_pci.ko: kernel/drivers/virtio/virtio_pci_modern_dev.ko \
kernel/drivers/virtio/virtio_pci_legacy_dev.ko kernel/drivers/virtio/virtio.ko \
kernel/drivers/virtio/virtio_ring.ko
kernel/fs/netfs/netfs.ko:
kernel/fs/fscache/fscache.ko: kernel/fs/netfs/netfs.ko
kernel/net/9p/9pnet.ko:
kernel/net/9p/9pnet_virtio.ko: kernel/drivers/virtio/virtio.ko kernel/net/9p/9pnet.ko \
kernel/drivers/virtio/virtio_ring.ko
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/fscache/fscache.ko kernel/fs/netfs/netfs.ko
kernel/net/can/can.ko:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko
kernel/drivers/net/can/dev/can-dev.ko:
kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko
"""


def _assert_deps_first(order: list[str], deps: dict[str, list[str]]) -> None:
    assert len(order) == len(set(order)), f"a module appears twice: {order}"
    for i, name in enumerate(order):
        for dep in deps[name]:
            assert dep in order[:i], f"{name} loaded before its dependency {dep}: {order}"


def test_module_name_normalises_dashes_and_suffixes() -> None:
    assert harness.module_name("kernel/net/can/can-raw.ko") == "can_raw"
    assert harness.module_name("kernel/fs/9p/9p.ko.xz") == "9p"
    assert harness.module_name("vcan.ko.zst") == "vcan"


def test_resolve_order_loads_every_dependency_first() -> None:
    paths, deps = harness.parse_modules_dep(MODULES_DEP)
    assert paths["can_raw"] == "kernel/net/can/can-raw.ko"
    assert deps["9p"] == ["9pnet", "fscache", "netfs"]
    order = harness.resolve_order(deps, ["virtio_pci", "9pnet_virtio", "9p", "can-raw", "vcan"])
    _assert_deps_first(order, deps)
    assert set(order) == set(deps)  # every module of the notes' list, nothing extra
    # The failure the notes saw: virtio before virtio_ring gives unknown symbols.
    assert order.index("virtio_ring") < order.index("virtio")


def test_resolve_order_names_unknown_module_and_cycle() -> None:
    with pytest.raises(ValueError, match=r"module can_bcm not in modules.dep"):
        harness.resolve_order({"can": []}, ["can_bcm"])
    with pytest.raises(ValueError, match=r"module netfs not in modules.dep \(needed by 9p\)"):
        harness.resolve_order({"9p": ["netfs"]}, ["9p"])
    with pytest.raises(ValueError, match=r"cycle: a -> b -> a"):
        harness.resolve_order({"a": ["b"], "b": ["a"]}, ["a"])


def test_parse_modules_dep_rejects_garbage() -> None:
    with pytest.raises(ValueError, match="line 2"):
        harness.parse_modules_dep("kernel/a.ko:\nnot a dep line\n")


def test_resolve_order_on_this_machines_kernel() -> None:
    deps_files = sorted(Path("/usr/lib/modules").glob("*/modules.dep"))
    if not deps_files:
        pytest.skip("no /usr/lib/modules/*/modules.dep (Debian package linux-image-amd64)")
    paths, deps = harness.parse_modules_dep(deps_files[-1].read_text())
    order = harness.resolve_order(deps, harness.ROOT_MODULES)
    _assert_deps_first(order, deps)
    for name in order:
        assert (deps_files[-1].parent / paths[name]).is_file()


def test_pick_kernel_takes_newest_with_modules(tmp_path: Path) -> None:
    boot, mods = tmp_path / "boot", tmp_path / "modules"
    boot.mkdir()
    for v in ("6.9.2-1-amd64", "6.10.0-1-amd64", "6.11.0-1-amd64"):
        (boot / f"vmlinuz-{v}").write_bytes(b"x")
    for v in ("6.9.2-1-amd64", "6.10.0-1-amd64"):  # 6.11 has no modules tree
        (mods / v).mkdir(parents=True)
        (mods / v / "modules.dep").write_text("")
    version, image = harness.pick_kernel(boot, mods)
    assert version == "6.10.0-1-amd64"  # natural order: 10 > 9
    assert image == boot / "vmlinuz-6.10.0-1-amd64"
    with pytest.raises(harness.HarnessError, match="linux-image-amd64"):
        harness.pick_kernel(boot, tmp_path / "nothing")


def test_is_static_elf(tmp_path: Path) -> None:
    assert not harness.is_static_elf(Path(os.path.realpath(sys.executable)))  # dynamic
    text = tmp_path / "script"
    text.write_text("#!/bin/sh\n")
    assert not harness.is_static_elf(text)
    busybox = harness.find_busybox()
    if busybox is None:
        pytest.skip("no static busybox (Debian package busybox-static)")
    assert harness.is_static_elf(busybox)


def test_cpio_archive_reads_back_with_busybox_cpio(tmp_path: Path) -> None:
    busybox = shutil.which("busybox")
    if busybox is None:
        pytest.skip("no busybox binary to read the archive back")
    w = harness.CpioWriter()
    w.directory("bin")
    w.file("bin/tool", b"#!/bin/sh\necho odd-length\n", 0o755)
    w.symlink("bin/sh", "tool")
    w.file("empty", b"")
    w.char_device("console", 5, 1)
    archive = w.finish()
    assert len(archive) % 4 == 0
    listing = (
        subprocess.run([busybox, "cpio", "-t"], input=archive, capture_output=True, check=True)
        .stdout.decode()
        .split()
    )
    assert listing == ["bin", "bin/tool", "bin/sh", "empty", "console"]
    # Extract everything but the device node (that needs root on some hosts).
    w2 = harness.CpioWriter()
    w2.directory("bin")
    w2.file("bin/tool", b"#!/bin/sh\necho odd-length\n", 0o755)
    w2.symlink("bin/sh", "tool")
    subprocess.run(
        [busybox, "cpio", "-id"], input=w2.finish(), cwd=tmp_path, check=True, capture_output=True
    )
    assert (tmp_path / "bin/tool").read_bytes() == b"#!/bin/sh\necho odd-length\n"
    assert os.access(tmp_path / "bin/tool", os.X_OK)
    assert os.readlink(tmp_path / "bin/sh") == "tool"


def _elf_with_note(name: bytes, n_type: int) -> bytes:
    """Smallest 64-bit little-endian ELF with one PT_NOTE program header."""
    note = struct.pack("<III", len(name), 4, n_type) + name + b"\0" * (-len(name) % 4)
    note += struct.pack("<I", 0x1000000)  # the 32-bit entry address (desc)
    ehdr = b"\x7fELF" + bytes([2, 1, 1]) + b"\0" * 9
    ehdr += struct.pack("<HHIQQQIHHHHHH", 2, 62, 1, 0, 64, 0, 0, 64, 56, 1, 0, 0, 0)
    phdr = struct.pack("<IIQQQQQQ", 4, 4, 64 + 56, 0, 0, len(note), len(note), 4)
    return ehdr + phdr + note


def test_pvh_note_detection() -> None:
    assert harness.has_pvh_note(_elf_with_note(b"Xen\0", 18))
    assert not harness.has_pvh_note(_elf_with_note(b"Xen\0", 17))  # other Xen note
    assert not harness.has_pvh_note(_elf_with_note(b"GNU\0", 18))
    assert not harness.has_pvh_note(Path(os.path.realpath(sys.executable)).read_bytes())
    assert not harness.has_pvh_note(b"not an elf at all")


@pytest.mark.parametrize("codec", ["xz", "gzip"])
def test_extract_vmlinux_finds_the_pvh_elf_after_junk(codec: str) -> None:
    elf = _elf_with_note(b"Xen\0", 18)
    packed = lzma.compress(elf, format=lzma.FORMAT_XZ) if codec == "xz" else gzip.compress(elf)
    # A bzImage: setup code, a payload that is no kernel, then the real payload.
    decoy = lzma.compress(b"decoy") if codec == "xz" else gzip.compress(b"decoy")
    assert harness.extract_vmlinux(b"MZ setup" + decoy + b"pad" + packed + b"trailer") == elf
    assert harness.extract_vmlinux(b"MZ setup" + decoy) is None


@pytest.mark.slow
def test_boot_image_of_this_machines_kernel(tmp_path: Path) -> None:
    images = sorted(Path("/boot").glob("vmlinuz-*"))
    if not images:
        pytest.skip("no /boot/vmlinuz-* (Debian package linux-image-amd64)")
    version = images[-1].name[len("vmlinuz-") :]
    out = harness.boot_image(images[-1], version, tmp_path)
    if out == images[-1]:
        pytest.skip(f"{images[-1]} has no xz/gzip PVH payload: QEMU boots the bzImage")
    assert harness.has_pvh_note(out.read_bytes())
    assert harness.boot_image(images[-1], version, tmp_path) == out  # cached


def test_qemu_command_is_tcg_offline_and_shares_root_read_only(tmp_path: Path) -> None:
    results = tmp_path / "a,b"  # QEMU needs ',' doubled inside option values
    cmd = harness.qemu_command(
        "qemu-system-x86_64", Path("/boot/vmlinuz-x"), Path("/c/i.cpio"), results
    )
    joined = " ".join(cmd)
    for flags in (
        ["-accel", "tcg"],
        ["-cpu", "max"],  # numpy needs SSE4.2/POPCNT, qemu64 has neither
        ["-smp", "2"],
        ["-m", "1024"],
        ["-nic", "none"],
        ["-kernel", "/boot/vmlinuz-x"],
        ["-initrd", "/c/i.cpio"],
    ):
        i = cmd.index(flags[0])
        assert cmd[i : i + len(flags)] == flags
    assert "-nographic" in cmd and "-no-reboot" in cmd
    assert "-enable-kvm" not in cmd  # a KVM boot hung on these machines (notes)
    shares = [cmd[i + 1] for i, a in enumerate(cmd) if a == "-virtfs"]
    assert shares[0] == (
        "local,path=/,mount_tag=host,security_model=passthrough,"
        "multidevs=remap,id=host0,readonly=on"
    )
    assert f"path={tmp_path}/a,,b,mount_tag=results" in shares[1]
    assert "readonly" not in shares[1]
    append = cmd[cmd.index("-append") + 1]
    assert "console=ttyS0" in append and "panic=-1" in append
    assert "netdev" not in joined


def test_guest_script_quotes_args_and_checkout(tmp_path: Path) -> None:
    checkout = Path("/srv/ci clone/ehss-rt")
    args = ["-k", "smoke and not slow", "--tb=short", "it's"]
    script = harness.guest_script(
        checkout, args, ci=True, passthrough={"EHSS_X": "a b", "EHSS_VCAN_REQUIRED": "0"}
    )
    path = tmp_path / "guest-cmd.sh"
    path.write_text(script)
    subprocess.run(["bash", "-n", str(path)], check=True)  # syntax only
    line = next(ln for ln in script.splitlines() if " -m pytest " in ln)
    words = shlex.split(line.split(" 2>&1 | tee ")[0])
    assert words == [
        "/srv/ci clone/ehss-rt/.venv/bin/python",
        "-m",
        "pytest",
        "-m",
        "vcan",
        "tests/vcan",
        "-ra",
        "-p",
        "no:hypothesispytest",
        "--junitxml=/run/ehss-results/junit.xml",
        *args,
    ]
    assert "cd '/srv/ci clone/ehss-rt'" in script
    assert "ip link add dev vcan0 type vcan" in script
    assert "export CI=true" in script and "export EHSS_VCAN_REQUIRED=1" in script
    assert "export HOME=/root" in script
    assert "export PATH='/srv/ci clone/ehss-rt/.venv/bin:/usr/local/sbin:" in script
    assert "export EHSS_X='a b'" in script
    assert "EHSS_VCAN_REQUIRED=0" not in script  # the harness's own settings win
    assert "/usr/sbin:/usr/bin" in script


def test_parse_status_prefers_file_then_last_console_marker() -> None:
    console = "boot\nEHSS_VCAN_STATUS=70\n...\nEHSS_VCAN_STATUS=5\n"
    assert harness.parse_status("0\n", console) == 0
    assert harness.parse_status(None, console) == 5
    assert harness.parse_status("", "garbage") is None
    assert harness.parse_status(None, "c\x1b[2JEHSS_VCAN_STATUS=2") == 2


@pytest.mark.slow
def test_junit_summary_of_a_real_pytest_run(tmp_path: Path) -> None:
    (tmp_path / "test_mix.py").write_text(
        "import pytest\n"
        "def test_ok(): assert 1 + 1 == 2\n"
        "def test_bad(): assert 1 == 2\n"
        "def test_skip(): pytest.skip('because')\n"
    )
    xml = tmp_path / "j.xml"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            f"--junitxml={xml}",
            "--rootdir",
            str(tmp_path),
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 1, r.stdout
    assert harness.junit_summary(xml.read_text()) == {
        "tests": 3,
        "failures": 1,
        "errors": 0,
        "skipped": 1,
        "passed": 1,
    }


def test_skip_is_a_failure_only_under_ci() -> None:
    assert harness.skip_exit_code(ci=False) == 0
    assert harness.skip_exit_code(ci=True) == 1
    assert harness.is_ci({"CI": "true"}) and harness.is_ci({"CI": "1"})
    assert not harness.is_ci({}) and not harness.is_ci({"CI": ""})


def _host_has_vcan0() -> bool:
    return vcan_conftest.vcan_missing_reason() is None


@pytest.mark.parametrize(("ci", "expected_rc"), [("", 0), ("true", 1)])
def test_run_suite_prints_skip_reason_when_no_vm_can_run(ci: str, expected_rc: int) -> None:
    if _host_has_vcan0():
        pytest.skip("this host has vcan0: run-suite.sh runs pytest directly, no VM path")
    env = dict(os.environ, CI=ci, VCAN_VM_QEMU="qemu-system-nonexistent", VCAN_VM_NO_INSTALL="1")
    r = subprocess.run(
        ["bash", str(RUN_SUITE), "-k", "smoke"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == expected_rc, r.stdout + r.stderr
    assert "vcan suite: SKIPPED: qemu-system-nonexistent not found" in r.stdout


@pytest.mark.slow
def test_vcan_tests_skip_with_exact_reason_on_this_host() -> None:
    if _host_has_vcan0():
        pytest.skip("this host has vcan0: nothing to skip")
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        expected = f"no vcan0: socket(AF_CAN) failed: {exc}"
    else:
        expected = "no vcan0: bind to vcan0 failed"
    assert vcan_conftest.vcan_missing_reason().startswith(expected)
    env = {k: v for k, v in os.environ.items() if k != "EHSS_VCAN_REQUIRED"}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:cacheprovider",
            "-rs",
            "-m",
            "vcan",
            "tests/vcan/test_vcan_smoke.py",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout
    assert expected in r.stdout
    # The host suite (`-m "not vcan"`) deselects every vcan test.
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:cacheprovider",
            "-q",
            "-m",
            "not vcan",
            "tests/vcan/test_vcan_smoke.py",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )
    assert r.returncode == 5, r.stdout  # nothing left to run on the host
