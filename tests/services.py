"""Real services for tests: a PostgreSQL 15 server and an `mlflow server` with basic auth.

Each runs in a temporary folder on a free loopback port and is stopped by its fixture
(tests/conftest.py: `postgres`, `mlflow_server`). initdb and pg_ctl refuse to run as root, so as
root they run as the `postgres` user (runuser) in a folder that user owns.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

PG_USER, PG_PASSWORD = "mlfst", "mlfst-test-pw"
ADMIN, ADMIN_PASSWORD = "admin", "mlfst-admin-pw-1"


def free_port() -> int:
    with contextlib.closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pg_bindir() -> Path | None:
    try:
        out = subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True,
                             check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return Path(out) if (Path(out) / "initdb").exists() else None


@dataclass
class Postgres:
    port: int
    bindir: Path

    def url(self, database: str = "postgres") -> str:
        return (f"postgresql+psycopg://{PG_USER}:{PG_PASSWORD}@127.0.0.1:{self.port}"
                f"/{database}")

    def create_database(self, name: str) -> str:
        """A new, empty database; its SQLAlchemy URL (psycopg 3)."""
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=self.port, user=PG_USER,
                             password=PG_PASSWORD, dbname="postgres", autocommit=True) as con:
            con.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


def _as_postgres(cmd: list[str]) -> list[str]:
    return ["runuser", "-u", "postgres", "--", *cmd] if os.geteuid() == 0 else cmd


@contextlib.contextmanager
def postgres_server() -> Iterator[Postgres]:
    bindir = pg_bindir()
    if bindir is None:
        raise RuntimeError("PostgreSQL is not installed (`pg_config --bindir` names no initdb): "
                           "apt-get install postgresql")
    tmp = Path(tempfile.mkdtemp(prefix="mlfst-pg-"))
    if os.geteuid() == 0:
        shutil.chown(tmp, "postgres", "postgres")
    data, port = tmp / "data", free_port()
    pwfile = tmp / "pw"
    pwfile.write_text(PG_PASSWORD + "\n")
    if os.geteuid() == 0:
        shutil.chown(pwfile, "postgres", "postgres")
    run = lambda *cmd: subprocess.run(_as_postgres([str(bindir / cmd[0]), *cmd[1:]]),  # noqa: E731
                                      check=True, capture_output=True, text=True)
    try:
        run("initdb", "-D", str(data), "-U", PG_USER, f"--pwfile={pwfile}",
            "--auth-host=scram-sha-256", "--auth-local=trust", "-E", "UTF8")
        # fsync off: a test database need not survive a power cut.
        opts = f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=off"
        run("pg_ctl", "-D", str(data), "-o", opts, "-l", str(tmp / "log"), "-w", "start")
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"PostgreSQL did not start: {exc.stderr}") from exc
    try:
        yield Postgres(port, bindir)
    finally:
        subprocess.run(_as_postgres([str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate",
                                     "stop"]), capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class MlflowServer:
    url: str
    artifacts: Path
    backend: str

    def env(self, user: str = ADMIN, password: str = ADMIN_PASSWORD) -> dict[str, str]:
        """The variables a client (a user, a tuning worker) runs with."""
        return {"MLFLOW_TRACKING_URI": self.url, "MLFLOW_TRACKING_USERNAME": user,
                "MLFLOW_TRACKING_PASSWORD": password}


def wait_http(url: str, proc: subprocess.Popen, timeout_s: float, log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"mlflow server exited {proc.returncode}:\n{log.read_text()}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except (urllib.error.URLError, OSError):
            time.sleep(0.3)
    raise RuntimeError(f"mlflow server did not answer {url} in {timeout_s} s:\n"
                       f"{log.read_text()[-3000:]}")


@contextlib.contextmanager
def mlflow_server(pg: Postgres, tmp: Path) -> Iterator[MlflowServer]:
    """`mlflow server --app-name basic-auth` on PostgreSQL (runs and users each in a database),
    artefacts proxied into tmp/artifacts."""
    backend, users = pg.create_database("mlflow"), pg.create_database("mlflow_auth")
    ini = tmp / "basic_auth.ini"
    ini.write_text(f"[mlflow]\ndefault_permission = READ\ndatabase_uri = {users}\n"
                   f"admin_username = {ADMIN}\nadmin_password = {ADMIN_PASSWORD}\n"
                   "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
                   # A password's hash is checked once a minute, not on every request.
                   "auth_cache_ttl_seconds = 60\n")
    port, artifacts, log = free_port(), tmp / "artifacts", tmp / "mlflow-server.log"
    mlflow_bin = Path(sys.executable).with_name("mlflow")
    cmd = [str(mlflow_bin), "server", "--backend-store-uri", backend, "--artifacts-destination",
           str(artifacts), "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
           "--app-name", "basic-auth"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    with open(log, "w") as out:
        # The secret key signs the auth app's CSRF tokens (the same on every server of a team).
        env.update(MLFLOW_AUTH_CONFIG_PATH=str(ini),
                   MLFLOW_FLASK_SERVER_SECRET_KEY=os.urandom(16).hex())
        proc = subprocess.Popen(cmd, env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_http(f"{url}/health", proc, 300, log)  # minutes on a loaded 2-core machine
        yield MlflowServer(url, artifacts, backend)
    finally:
        # The server's own process group (its web workers): only what this fixture started.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 15)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            proc.wait()
