"""The systemd units that deploy both roles (deploy/systemd, docs/pi.md): systemd's own checker passes them as
they would be installed, and the Pi role's unit, run by a real systemd (this machine's system booted in a
container by systemd-nspawn), is started again after its process is killed."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, free_port, wait_until

UNITS = ROOT / "deploy" / "systemd"
NAMES = ("swarmlight-pi.service", "swarmlight-pc.service")


def test_both_units_pass_systemd_analyze_verify_as_installed(tmp_path):
    """In a root laid out as an installed system (systemd's own units, the project's command at
    /opt/swarmlight/.venv/bin/swarmlight, the units in /etc/systemd/system): no error and no warning. A unit with
    a bad value or an unknown key only warns (exit 0), so the output must be empty as well."""
    root = tmp_path / "root"
    (root / "opt/swarmlight/.venv/bin").mkdir(parents=True)
    shutil.copy2(ROOT / ".venv/bin/swarmlight", root / "opt/swarmlight/.venv/bin/swarmlight")
    shutil.copytree("/usr/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    for n in NAMES:
        shutil.copy(UNITS / n, root / "etc/systemd/system" / n)
    p = subprocess.run(["systemd-analyze", "verify", f"--root={root}",
                        *(str(root / "etc/systemd/system" / n) for n in NAMES)], capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout + p.stderr == "", p.stdout + p.stderr
    # the check can fail: a wrong value is reported
    bad = root / "etc/systemd/system/swarmlight-pi.service"
    bad.write_text(bad.read_text().replace("Restart=on-failure", "Restart=sometimes"))
    p = subprocess.run(["systemd-analyze", "verify", f"--root={root}", str(bad)], capture_output=True, text=True)
    assert "restart specifier" in p.stdout + p.stderr


class Container:
    """This machine's own system booted by systemd-nspawn (its /usr read-only, the rest of its root a tmpfs of its own),
    with the repository at its own path and at /opt/swarmlight, /etc/swarmlight, and the Pi role's unit."""

    def __init__(self, tmp: Path, etc: Path):
        self.tmp = tmp
        passwd, group = tmp / "passwd", tmp / "group"
        passwd.write_text(Path("/etc/passwd").read_text() + "swarmlight:x:990:990::/var/lib/swarmlight:/bin/sh\n")
        groups = Path("/etc/group").read_text()
        have = {line.split(":")[0] for line in groups.splitlines()}
        # the unit's supplementary groups, as Raspberry Pi OS has them (video for V4L2, render for KMS/DRM)
        groups += "".join(f"{g}:x:{gid}:\n" for g, gid in (("video", 44), ("render", 105)) if g not in have)
        group.write_text(groups + "swarmlight:x:990:\n")
        # the venv's interpreter, wherever this machine keeps it (a pyenv's is under /root, which only root may
        # enter: so the role runs as root here; on a Pi the project's .venv is made from the system's python3)
        python = Path(sys.base_prefix).resolve()
        dropin = tmp / "test.conf"
        dropin.write_text("[Service]\nUser=root\nGroup=root\n")
        # its /etc is empty, so its boot is a first boot, which enables every unit installed (postgresql ...,
        # and the role's own unit before the test starts it): only what the system itself needs is started
        preset = tmp / "test.preset"
        preset.write_text("disable *\n")
        self.log = open(tmp / "nspawn.log", "wb")
        self.name = f"swarmlight-test-{os.getpid()}"
        self.proc = subprocess.Popen(
            # CAP_IPC_LOCK: nspawn's seccomp filter denies mlock without it (zenoh locks its shared memory,
            # "Unable to create POSIX shm segment"), where a system of its own allows it within RLIMIT_MEMLOCK
            ["systemd-nspawn", "-q", "-D", "/", "--volatile=yes", "--register=no", "--keep-unit",
             "--capability=CAP_IPC_LOCK",
             f"--machine={self.name}", f"--bind-ro={ROOT}", f"--bind-ro={ROOT}:/opt/swarmlight",
             f"--bind-ro={etc}:/etc/swarmlight", f"--bind-ro={passwd}:/etc/passwd", f"--bind-ro={group}:/etc/group",
             f"--bind-ro={UNITS / NAMES[0]}:/etc/systemd/system/{NAMES[0]}",
             f"--bind-ro={dropin}:/etc/systemd/system/{NAMES[0]}.d/test.conf",
             f"--bind-ro={preset}:/etc/systemd/system-preset/00-test.preset",
             f"--bind-ro={python}", "-b", "systemd.firstboot=off"],
            stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            self.leader = wait_until(self._leader, 30, 0.2, what="the container's init")
            # the system's own boot (journald, dbus, logind ...): under a second alone, over 90 s once beside the
            # lockstep pass, past 240 s once in CI with every installed unit enabled (before the preset above,
            # cause not seen); the bound is generous; one that does not boot is closed and its jobs reported
            try:
                wait_until(lambda: self.systemctl("is-system-running").stdout.strip() in ("running", "degraded"),
                           240, 0.5, what="the container's system booted")
            except AssertionError as e:
                r = self.systemctl("is-system-running")
                state = (r.stdout + r.stderr).strip()
                raise AssertionError(f"{e} (it is {state!r}); its jobs:\n{self.systemctl('list-jobs').stdout}"
                                     f"{self.run('journalctl', '-b', '--no-pager', '-o', 'cat').stdout[-3000:]}"
                                     ) from None
        except BaseException:
            self.close()           # no container left behind (one left running took a core from the next tests)
            raise

    def _leader(self) -> int | None:
        if self.proc.poll() is not None:
            raise AssertionError(f"systemd-nspawn exited {self.proc.returncode}: "
                                 f"{(self.tmp / 'nspawn.log').read_text(errors='replace')[-2000:]}")
        # the child that is systemd: before it execs, nspawn's first child is a helper of its own, and a leader
        # taken then was no init (systemctl through it answered nothing for 240 s: CI, and here once)
        kids = subprocess.run(["pgrep", "-P", str(self.proc.pid)], capture_output=True, text=True).stdout.split()
        for k in kids:
            try:
                if Path(f"/proc/{k}/comm").read_text().strip() == "systemd":
                    return int(k)
            except OSError:
                continue
        return None

    def run(self, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(["nsenter", "-t", str(self.leader), "-m", "-u", "-i", "-p", "--", *argv],
                              capture_output=True, text=True, timeout=60)

    def systemctl(self, *args: str) -> subprocess.CompletedProcess:
        return self.run("systemctl", *args)

    def journal(self, unit: str) -> str:
        return self.run("journalctl", "-u", unit, "--no-pager", "-o", "cat").stdout[-3000:]

    def wait(self, cond, timeout: float, what: str, unit: str):
        """wait_until, its error naming the unit's journal as it is when the wait gives up."""
        try:
            return wait_until(cond, timeout, 0.5, what=what)
        except AssertionError as e:
            raise AssertionError(f"{e}; {unit}'s journal:\n{self.journal(unit)}") from None

    def show(self, unit: str, prop: str) -> str:
        return self.systemctl("show", "-p", prop, "--value", unit).stdout.strip()

    def close(self) -> None:
        try:
            if getattr(self, "leader", None) is None:
                raise RuntimeError("no init to power off")
            self.systemctl("poweroff")
            self.proc.wait(30)
        except Exception:
            pass
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        self.log.close()


def test_the_pi_units_role_is_started_again_after_a_kill(tmp_path):
    """The unit as deployed, its role's options from /etc/swarmlight/swarmlight.env (the simulated arena, a
    plain listener on loopback, no recording): active, its process killed with SIGKILL, started again by systemd
    (Restart=on-failure) with a new process, which comes up as the first did."""
    etc = tmp_path / "etc"
    etc.mkdir()
    (etc / "swarmlight.toml").write_text("# the defaults (config/swarmlight.toml)\n")
    port = free_port()
    (etc / "swarmlight.env").write_text(f"SWARM_ARGS=--sim --robots 2 --no-record --no-multicast "
                                        f"--listen tcp/127.0.0.1:{port}\n")
    box = Container(tmp_path, etc)
    unit = NAMES[0]
    try:
        r = box.systemctl("start", unit)
        assert r.returncode == 0, r.stderr + box.journal(unit)

        def up_with_services():
            pid = int(box.show(unit, "MainPID") or 0)
            kids = box.run("pgrep", "-P", str(pid)).stdout.split() if pid else []
            return pid if box.show(unit, "ActiveState") == "active" and len(kids) >= 3 else None
        first = box.wait(up_with_services, 60, "the Pi role up with its services", unit)
        assert box.show(unit, "NRestarts") == "0"
        # killed inside the container's PID namespace, where systemd counts its MainPID
        box.run("kill", "-KILL", str(first))
        second = box.wait(lambda: (p := up_with_services()) and p != first and p, 60,
                          "the unit started again with a new process", unit)
        assert second != first and box.show(unit, "NRestarts") == "1"
        log = box.journal(unit)
        assert "Main process exited, code=killed, status=9/KILL" in log, log
    finally:
        box.close()
