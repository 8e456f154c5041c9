#!/usr/bin/python3
"""Static check of docker/ (there is no Docker engine on the CI machine): the compose file parses
(python3-yaml), every file it references exists, every config a command names is in config/,
the services wait for a healthy broker, the e2e service runs the same scenario as the native
e2e test, and the Dockerfile builds with scripts/setup on bookworm into non-root images."""
import ast
import os
import re
import sys

import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOCKER = os.path.join(ROOT, "docker")
failures = []


def check(ok, what):
    print(("ok    " if ok else "FAIL  ") + what)
    if not ok:
        failures.append(what)


with open(os.path.join(DOCKER, "docker-compose.yml")) as f:
    compose = yaml.safe_load(f)
services = compose.get("services", {})
for name in ("broker", "server", "plant", "plant-e2e", "e2e"):
    check(name in services, f"service {name} defined")

# Mounts: host paths exist; container /etc/aemc is config/.
mounts = {}
for name, svc in services.items():
    for v in svc.get("volumes", []):
        host, _, rest = v.partition(":")
        container = rest.split(":")[0]
        if host.startswith("."):
            path = os.path.normpath(os.path.join(DOCKER, host))
            check(os.path.exists(path), f"{name}: mounted {host} exists ({path})")
            mounts[(name, container)] = path
        else:
            check(host in compose.get("volumes", {}), f"{name}: named volume {host} declared")

# Build: the Dockerfile and its targets.
with open(os.path.join(DOCKER, "Dockerfile")) as f:
    dockerfile = f.read()
stages = set(re.findall(r"^FROM\s+\S+\s+AS\s+(\S+)", dockerfile, re.M))
for name, svc in services.items():
    b = svc.get("build")
    if b:
        check(os.path.normpath(os.path.join(DOCKER, b["context"])) == ROOT,
              f"{name}: build context is the repository")
        check(os.path.exists(os.path.join(ROOT, b["dockerfile"])), f"{name}: {b['dockerfile']} exists")
        check(b.get("target") in stages, f"{name}: target {b.get('target')} is a Dockerfile stage")
check(re.search(r"^FROM debian:bookworm AS build", dockerfile, re.M) is not None,
      "build stage is Debian bookworm")
check("./scripts/setup" in dockerfile, "build stage uses scripts/setup (Paho C++ from source)")
check(re.search(r"^USER aemc", dockerfile, re.M) is not None, "runtime images run as user aemc")
for src in re.findall(r"^COPY (?!--from)(\S+) ", dockerfile, re.M):
    check(src == "." or os.path.exists(os.path.join(ROOT, src)), f"Dockerfile COPY {src} exists")

# Commands: every --config names a file of config/ through the /etc/aemc mount.
for name, svc in services.items():
    cmd = svc.get("command", [])
    for i, a in enumerate(cmd):
        if a == "--config" and i + 1 < len(cmd):
            path = cmd[i + 1]
            check(path.startswith("/etc/aemc/") and
                  os.path.exists(os.path.join(ROOT, "config", path[len("/etc/aemc/"):])),
                  f"{name}: --config {path} is a file in config/")
        if a == "--config-dir":
            check(cmd[i + 1] == "/etc/aemc", f"{name}: --config-dir is the config/ mount")
    if "--broker" in cmd:
        check(cmd[cmd.index("--broker") + 1] == "tcp://broker:1883", f"{name}: talks to the broker service")
    if name not in ("broker", "etcd"):
        dep = svc.get("depends_on", {}).get("broker", {})
        check(dep.get("condition") == "service_healthy", f"{name}: waits for a healthy broker")
check("healthcheck" in services.get("broker", {}), "broker has a healthcheck")
broker_conf = mounts.get(("broker", "/mosquitto/config/mosquitto.conf"))
check(broker_conf is not None and "listener 1883" in open(broker_conf).read(),
      "broker config listens on 1883")

# The e2e scenario is the native one (tests/e2e/e2e.py).
with open(os.path.join(ROOT, "tests", "e2e", "e2e.py")) as f:
    tree = ast.parse(f.read())
consts = {t.id: ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
          for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, (ast.Constant, ast.List))}
pe = services.get("plant-e2e", {}).get("command", [])
joined = " ".join(pe)
check(" ".join(consts.get("IMPAIR", ["?"])) in joined,
      f"plant-e2e impairments {consts.get('IMPAIR')} match tests/e2e/e2e.py")
check("--duration" in pe and float(pe[pe.index("--duration") + 1]) == consts.get("DURATION_S"),
      f"plant-e2e duration matches DURATION_S = {consts.get('DURATION_S')}")
e2e_cmd = services.get("e2e", {}).get("command", [])
check("--plant-summary" in e2e_cmd and "--summary-json" in pe and
      e2e_cmd[e2e_cmd.index("--plant-summary") + 1] == pe[pe.index("--summary-json") + 1],
      "e2e reads the summary plant-e2e writes")
check(services.get("e2e", {}).get("depends_on", {}).get("plant-e2e") is not None,
      "e2e starts plant-e2e")

# The cluster profile: etcd (Debian's etcd-server, built here) and two replicas of the server
# on one cluster config, with distinct instance ids, waiting for a healthy etcd.
import json  # noqa: E402
for name in ("etcd", "server-a", "server-b"):
    check("cluster" in services.get(name, {}).get("profiles", []), f"{name} is in the cluster profile")
check("healthcheck" in services.get("etcd", {}), "etcd has a healthcheck")
check(re.search(r"^FROM \S+ AS etcd$", dockerfile, re.M) is not None and "etcd-server" in dockerfile,
      "the etcd stage installs Debian's etcd-server")
ids = []
for name in ("server-a", "server-b"):
    cmd = services.get(name, {}).get("command", [])
    check(services.get(name, {}).get("depends_on", {}).get("etcd", {}).get("condition") ==
          "service_healthy", f"{name}: waits for a healthy etcd")
    if "--instance-id" in cmd:
        ids.append(cmd[cmd.index("--instance-id") + 1])
    if "--config" in cmd:
        path = os.path.join(ROOT, "config", cmd[cmd.index("--config") + 1][len("/etc/aemc/"):])
        if os.path.exists(path):
            conf = json.load(open(path))
            check(conf.get("cluster", {}).get("etcd_endpoints") == ["http://etcd:2379"],
                  f"{name}: its config's cluster.etcd_endpoints is the etcd service")
            check(conf.get("checkpoint", {}).get("rate_hz", 0) > 0, f"{name}: checkpoints on")
check(len(ids) == 2 and len(set(ids)) == 2, f"the replicas have distinct instance ids ({ids})")

# The runtime stage installs a package for every shared library the built binaries need
# (readelf NEEDED -> the file ldd resolves -> dpkg -S), but for the slim image's own.
BASE = {"libc6", "libgcc-s1", "libstdc++6", "libsystemd0"}
runtime = re.search(r"^FROM \S+ AS runtime\n(.*?)^FROM", dockerfile, re.M | re.S)
installed = set(re.findall(r"\b(lib[a-z0-9.+-]+)\b", runtime.group(1))) if runtime else set()
bin_dir = sys.argv[1] if len(sys.argv) > 1 else None  # none: a sanitizer build, not checked
import subprocess  # noqa: E402
if bin_dir is None:
    print("skip  runtime libraries: no binaries given (a sanitizer build links libasan)")
for exe in ("aemc-server", "aemc-plant", "aemc-sim") if bin_dir else ():
    path = os.path.join(bin_dir, exe)
    if not os.path.exists(path):
        print(f"skip  {exe}: not built in {bin_dir}")
        continue
    needed = re.findall(r"\(NEEDED\).*\[(.+)\]", subprocess.run(
        ["readelf", "-d", path], capture_output=True, text=True).stdout)
    resolved = dict(re.findall(r"^\s*(\S+) => (\S+)", subprocess.run(
        ["ldd", path], capture_output=True, text=True).stdout, re.M))
    for so in needed:
        real = os.path.realpath(resolved.get(so, so))
        owner = ""
        # usrmerge: dpkg may know the file under /lib or under /usr/lib.
        for candidate in (real, real[4:] if real.startswith("/usr/") else "/usr" + real):
            found = subprocess.run(["dpkg", "-S", candidate], capture_output=True, text=True)
            if found.returncode == 0:
                owner = found.stdout.split(":")[0].strip()
                break
        check(owner in BASE or owner in installed,
              f"{exe}: {so} ({owner or 'no package'}) is installed in the runtime image")

# The systemd unit shipped for deployments names a real config and the daemon's flags.
unit = open(os.path.join(ROOT, "config", "aemc-server.service")).read()
exec_start = re.search(r"^ExecStart=(.*)$", unit, re.M)
check(exec_start is not None and exec_start.group(1).split()[0] == "/usr/local/bin/aemc-server",
      "systemd unit starts /usr/local/bin/aemc-server")
args = exec_start.group(1).split() if exec_start else []
check("--config" in args and os.path.basename(args[args.index("--config") + 1]) in
      os.listdir(os.path.join(ROOT, "config")), "systemd unit's --config is a file of config/")
check(re.search(r"^KillSignal=SIGTERM", unit, re.M) is not None, "systemd stops it with SIGTERM")

print(f"{len(failures)} failed" if failures else "all compose checks passed")
sys.exit(1 if failures else 0)
