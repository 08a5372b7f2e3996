"""Load benchmark of the benchmark server on loopback: uploads/s, leaderboard reads/s, p50/p99 latency.

Starts ``graspnet-planar serve`` (uvicorn, one process, no inline workers) on a synthetic tiny
GraspNet tree, creates teams, fills a leaderboard with results recorded through the queue's own
calls (no scoring: the web side is what is measured), then drives it from one asyncio process
with ``httpx.AsyncClient`` at each concurrency:

- upload: ``POST /api/v1/phases/open/submissions`` of a valid 8-view planar-v1 zip (each is
  streamed, hashed, stored, validated against the ground truth, quota-checked and queued);
- leaderboard JSON / CSV / HTML: the public reads of ``/api/v1/phases/open/leaderboard``,
  ``.../leaderboard.csv`` and ``/phases/open``;
- submission status: ``GET /api/v1/submissions/{id}`` with a token (what ``submit --wait`` polls).

Run from the repository root::

    .venv/bin/python benchmarks/bench_server.py                      # SQLite (the embedded default)
    .venv/bin/python benchmarks/bench_server.py --database postgresql+psycopg://postgres@127.0.0.1:5432/bench

Client and server share the machine's cores: numbers are for the pair, not the server alone.
Results: docs/benchmarks.md ("Benchmark server").
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine_info import machine


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(folder: Path, root: Path, database: str | None) -> Path:
    text = f"""schema = 1
[benchmark]
name = "bench-server"
title = "Server load benchmark"
ground_truth = "{root}"
[server]
database = "{database or f"sqlite:///{folder / 'bench.db'}"}"
artefacts = "{folder / "artefacts"}"
upload_limit_mb = 16
[[phase]]
name = "open"
start = 2020-01-01T00:00:00Z
end = 2099-01-01T00:00:00Z
scenes = [0, 1]
cameras = ["realsense", "kinect"]
protocol = "graspnet-1billion-v1"
max_per_day = 100000
max_total = 100000
"""
    path = folder / "benchmark.toml"
    path.write_text(text)
    return path


def make_submission(root: Path, out: Path, n: int) -> Path:
    from benchmark.submission import SubmissionWriter
    from graspnet_planar.sources.graspnet import GraspNetDataset

    ds, rng = GraspNetDataset(root), np.random.default_rng(0)
    with SubmissionWriter(out, "planar-v1", camera="realsense", meta={"method": "load test"}) as w:
        for scene in (0, 1):
            k = ds.intrinsics(scene, "realsense")
            for view in ds.view_ids(scene, "realsense"):
                rows = np.stack(
                    [
                        rng.uniform(0.3, 0.7, n) * k.width,
                        rng.uniform(0.3, 0.7, n) * k.height,
                        rng.uniform(0.4, 0.8, n),
                        rng.uniform(20, 80, n),
                        rng.uniform(10, 30, n),
                        rng.uniform(-1.5, 1.5, n),
                        rng.uniform(0, 1, n),
                    ],
                    axis=1,
                )
                w.write_view(scene, "realsense", view, rows)
    return out


def populate(config_path: Path, teams: int) -> list[str]:
    """Teams with tokens, each with one finished submission on the leaderboard (results recorded
    through claim_job/complete_job with a synthetic report); returns the tokens."""
    from benchmark.server import db, services
    from benchmark.server.config import ServerConfig
    from benchmark.server.storage import ArtefactStore

    config = ServerConfig.load(config_path)
    db.upgrade(config.database)
    engine = db.make_engine(config.database)
    sessions, store = db.session_factory(engine), ArtefactStore(config.artefacts)
    pred = make_submission(config.ground_truth, config_path.with_name("seed.zip"), 20)
    tokens, rng = [], np.random.default_rng(1)
    for i in range(teams):
        with sessions() as session:
            team = services.create_team(session, f"team-{i:03d}")
            tokens.append(services.issue_token(session, team))
            services.accept_submission(session, config, store, team, "open", pred, method=f"method {i}")
        job = services.claim_job(sessions, "bench-seed", config)
        assert job is not None
        ap = float(rng.uniform(0.1, 0.6))
        services.complete_job(sessions, job.job_id, job.lease, {"results": {"AP": ap, "AP0.8": ap, "AP0.4": ap}})
    engine.dispose()
    return tokens


async def drive(url: str, requests: list[tuple[str, str, dict, bytes | None]], concurrency: int):
    """Send the requests with ``concurrency`` in flight; returns (seconds, latencies in s, error count)."""
    import httpx

    queue: asyncio.Queue = asyncio.Queue()
    for r in requests:
        queue.put_nowait(r)
    latencies: list[float] = []
    errors = 0
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=120.0, limits=limits) as client:

        async def worker() -> None:
            nonlocal errors
            while not queue.empty():
                method, path, headers, body = queue.get_nowait()
                t = time.perf_counter()
                r = await client.request(method, path, headers=headers, content=body)
                latencies.append(time.perf_counter() - t)
                if r.status_code >= 400:
                    errors += 1

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        seconds = time.perf_counter() - t0
    return seconds, latencies, errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--database", default=None, help="SQLAlchemy URL of an EMPTY database (default: SQLite file)")
    ap.add_argument("--concurrency", default="1,8", help="comma-separated concurrencies")
    ap.add_argument("--uploads", type=int, default=60, help="uploads per run")
    ap.add_argument("--reads", type=int, default=400, help="reads per run")
    ap.add_argument("--teams", type=int, default=50, help="teams on the leaderboard")
    ap.add_argument("--rounds", type=int, default=3, help="runs per cell; the table shows the median run")
    ap.add_argument("--root", type=Path, default=None, help="GraspNet tree (default: a synthetic tiny one)")
    args = ap.parse_args()
    concurrencies = [int(c) for c in args.concurrency.split(",")]

    tmp = Path(tempfile.mkdtemp(prefix="bench-server-"))
    root = args.root
    if root is None:
        from graspnet_planar.synth.generate import SynthConfig, generate_dataset

        root = tmp / "graspnet"
        generate_dataset(
            root,
            SynthConfig(scenes=(0, 1), views=4, objects_per_scene=3, num_objects=3, label_density="tiny", seed=7),
            jobs=2,
        )
    config_path = write_config(tmp, root, args.database)
    tokens = populate(config_path, args.teams)
    upload = make_submission(root, tmp / "upload.zip", 200).read_bytes()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(tmp / "serve.log", "wb")  # closed below
    serve = [sys.executable, "-m", "graspnet_planar", "serve", "--config", str(config_path), "--port", str(port)]
    server = subprocess.Popen(serve, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        import httpx

        for _ in range(600):
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        else:
            raise SystemExit(f"the server did not start; see {tmp / 'serve.log'}")
        auth = {"Authorization": f"Bearer {tokens[0]}"}
        zip_headers = {**auth, "Content-Type": "application/zip"}
        first = httpx.post(url + "/api/v1/phases/open/submissions", headers=zip_headers, content=upload)
        assert first.status_code == 202, first.text
        sub_id = first.json()["id"]
        board = httpx.get(url + "/api/v1/phases/open/leaderboard?camera=realsense").json()
        assert len(board["rows"]) == args.teams

        cells = {
            "upload (8 views, validated)": [("POST", "/api/v1/phases/open/submissions", zip_headers, upload)]
            * args.uploads,
            "leaderboard JSON": [("GET", "/api/v1/phases/open/leaderboard?camera=realsense", {}, None)] * args.reads,
            "leaderboard CSV": [("GET", "/api/v1/phases/open/leaderboard.csv?camera=realsense", {}, None)] * args.reads,
            "leaderboard page (HTML, 2 cameras)": [("GET", "/phases/open", {}, None)] * args.reads,
            "submission status (token)": [("GET", f"/api/v1/submissions/{sub_id}", auth, None)] * args.reads,
        }
        asyncio.run(drive(url, cells["leaderboard JSON"][:50], 4))  # warm-up
        rows = []
        for name, requests in cells.items():
            for c in concurrencies:
                runs = [asyncio.run(drive(url, requests, c)) for _ in range(args.rounds)]
                runs.sort(key=lambda r: r[0])
                seconds, lat, errors = runs[len(runs) // 2]
                lat_ms = np.asarray(lat) * 1000.0
                rows.append(
                    (
                        name,
                        c,
                        len(requests),
                        len(requests) / seconds,
                        float(np.percentile(lat_ms, 50)),
                        float(np.percentile(lat_ms, 99)),
                        errors,
                    )
                )
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(30)
        log.close()

    backend = "PostgreSQL" if args.database and args.database.startswith("postgresql") else "SQLite (WAL)"
    print(f"# {machine()}")
    print(
        f"# {dt.date.today().isoformat()}, {backend}, uvicorn 1 process, {args.teams} teams on the board, "
        f"upload {len(upload) / 1024:.0f} KiB, median of {args.rounds} runs per row"
    )
    print("| operation | concurrency | requests | req/s | p50 ms | p99 ms | errors |")
    print("|---|---|---|---|---|---|---|")
    for name, c, n, rate, p50, p99, errors in rows:
        print(f"| {name} | {c} | {n} | {rate:.1f} | {p50:.1f} | {p99:.1f} | {errors} |")


if __name__ == "__main__":
    main()
