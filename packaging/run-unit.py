#!/usr/bin/env python3
"""Run a systemd service's ExecStart by hand, as systemd would, where systemd is not PID 1
(a container, a chroot): the unit's User=/Group=/SupplementaryGroups= (setpriv),
NoNewPrivileges= (setpriv), LimitRTPRIO=/LimitMEMLOCK= (prlimit), Nice= (nice),
CPUAffinity= (taskset), Environment=/EnvironmentFile= (systemd's $VAR and ${VAR}
expansion), WorkingDirectory= and StateDirectory= (created, owned by the user);
ExecStartPre= first, then ExecStart= replaces this process (its pid is the service's).
Needs root. A test harness for the package (packaging/README.md), not a service manager:
no restarts, cgroups, journal, ProtectSystem=/ProtectHome= or other sandboxing.

    packaging/run-unit.py /lib/systemd/system/crossvs-servo.service
    packaging/run-unit.py UNIT --exec crossvs-servo check --config /etc/crossvs/servo.toml --deployment
    packaging/run-unit.py UNIT --print       the command line it would run
    packaging/run-unit.py UNIT --print --as-systemd    ... where it may raise every limit

--exec runs another command under the unit's settings (the first word looked up in
/usr/bin when it has no slash).
"""
import os
import re
import shlex
import subprocess
import sys


CAP_SYS_RESOURCE = 24


def resource_module():
    import resource
    return resource


def has_cap(bit):
    """Whether this process has capability `bit` in its effective set."""
    for line in open("/proc/self/status"):
        if line.startswith("CapEff:"):
            return bool(int(line.split()[1], 16) >> bit & 1)
    return False


def parse_unit(path):
    """The [Service] settings as a list of (key, value), in order (keys repeat)."""
    section, items, pending = None, [], ""
    for raw in open(path):
        line = raw.rstrip("\n")
        if pending:
            line, pending = pending + line, ""
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        s = line.strip()
        if not s or s[0] in "#;":
            continue
        if s.startswith("[") and s.endswith("]"):
            section = s[1:-1]
            continue
        if section == "Service" and "=" in s:
            k, v = s.split("=", 1)
            items.append((k.strip(), v.strip()))
    return items


def read_env_file(path, env):
    optional = path.startswith("-")
    path = path.lstrip("-")
    try:
        text = open(path).read()
    except FileNotFoundError:
        if optional:
            return
        raise
    for line in text.splitlines():
        s = line.strip()
        if not s or s[0] in "#;" or "=" not in s:
            continue
        k, v = s.split("=", 1)
        v = v.strip()
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "\"'":
            v = v[1:-1]
        env[k.strip()] = v


def expand(cmdline, env):
    """systemd's ExecStart= expansion: ${VAR} is one word, $VAR is split on whitespace
    (nothing when empty)."""
    out = []
    for word in shlex.split(cmdline):
        m = re.fullmatch(r"\$([A-Za-z_][A-Za-z0-9_]*)", word)
        if m:
            out.extend(env.get(m.group(1), "").split())
            continue
        out.append(re.sub(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}", lambda m: env.get(m.group(1), ""), word))
    return out


def main():
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    unit, args = args[0], args[1:]
    show = "--print" in args
    as_systemd = "--as-systemd" in args
    args = [a for a in args if a not in ("--print", "--as-systemd")]
    items = parse_unit(unit)
    get = lambda k, d=None: next((v for key, v in reversed(items) if key == k), d)
    env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "LANG": os.environ.get("LANG", "C.UTF-8")}
    for k, v in items:
        if k == "Environment":
            for assignment in shlex.split(v):
                name, _, value = assignment.partition("=")
                env[name] = value
        elif k == "EnvironmentFile":
            read_env_file(v, env)
    user = get("User", "root")
    group = get("Group", user)
    env.update({"USER": user, "LOGNAME": user, "HOME": get("WorkingDirectory", "/")})
    if args[:1] == ["--exec"]:
        cmd = args[1:]
        if cmd and "/" not in cmd[0]:
            cmd[0] = "/usr/bin/" + cmd[0]
    else:
        cmd = expand(get("ExecStart").lstrip("-@+!"), env)
    wrap = []
    if get("CPUAffinity"):
        wrap += ["taskset", "-c", ",".join(get("CPUAffinity").split())]
    if get("Nice"):
        wrap += ["nice", "-n", get("Nice")]
    # The limits, raised by prlimit as systemd raises them. Raising a hard limit takes
    # CAP_SYS_RESOURCE, which systemd has and a sandbox's root may lack: there the service
    # gets the capability that lifts the limit instead (CAP_SYS_NICE for LimitRTPRIO=,
    # CAP_IPC_LOCK for LimitMEMLOCK=, as ambient capabilities), and says so.
    limits, caps = [], []
    for key, opt, resource, cap in (("LimitRTPRIO", "--rtprio", resource_module().RLIMIT_RTPRIO, "sys_nice"),
                                    ("LimitMEMLOCK", "--memlock", resource_module().RLIMIT_MEMLOCK, "ipc_lock")):
        v = get(key)
        if not v:
            continue
        wanted = resource_module().RLIM_INFINITY if v == "infinity" else int(v)
        hard = resource_module().getrlimit(resource)[1]
        within = hard == resource_module().RLIM_INFINITY or (wanted != resource_module().RLIM_INFINITY and wanted <= hard)
        if within or as_systemd or has_cap(CAP_SYS_RESOURCE):
            v = "unlimited" if v == "infinity" else v
            limits.append(f"{opt}={v}:{v}")
        else:
            caps.append(cap)
            print(f"run-unit: {key}={v} cannot be set here (hard limit {hard}, no CAP_SYS_RESOURCE): "
                  f"the service gets CAP_{cap.upper()} instead", file=sys.stderr)
    if limits:
        wrap += ["prlimit"] + limits
    groups = ",".join(g for g in [group] + (get("SupplementaryGroups") or "").split())
    wrap += ["setpriv", f"--reuid={user}", f"--regid={group}", f"--groups={groups}"]
    if caps:
        c = ",".join("+" + c for c in caps)
        wrap += [f"--inh-caps={c}", f"--ambient-caps={c}"]
    if get("NoNewPrivileges", "no") in ("yes", "true", "on", "1"):
        wrap.append("--no-new-privs")
    wrap.append("--")
    envs = ["env", "-i"] + [f"{k}={v}" for k, v in sorted(env.items())]
    pre = [] if args[:1] == ["--exec"] else [expand(v.lstrip("-@+!"), env) for k, v in items if k == "ExecStartPre"]
    if show:
        for c in pre + [cmd]:
            print(shlex.join(wrap + envs + c))
        return 0
    for d in (get("StateDirectory") or "").split():
        path = os.path.join("/var/lib", d)
        os.makedirs(path, exist_ok=True)
        subprocess.run(["chown", f"{user}:{group}", path], check=True)
        os.chmod(path, int(get("StateDirectoryMode", "0755"), 8))
    os.chdir(get("WorkingDirectory", "/"))
    for c in pre:
        rc = subprocess.run(wrap + envs + c).returncode
        if rc != 0:
            print(f"run-unit: ExecStartPre {shlex.join(c)} exited {rc}", file=sys.stderr)
            return rc
    # The service's process itself (each wrapper execs the next): a signal to this pid
    # reaches it, as systemd's KillSignal= would.
    sys.stdout.flush()
    os.execvp(wrap[0], wrap + envs + cmd)


if __name__ == "__main__":
    sys.exit(main())
