"""The benchmark server: a FastAPI web app, a database-backed job queue and scoring workers.

``graspnet-planar serve`` runs the web app, ``graspnet-planar worker`` scores queued submissions,
``graspnet-planar server ...`` holds the host's admin commands. The pieces:

- :mod:`~benchmark.server.config` — the versioned benchmark definition (TOML): phases, quotas, limits.
- :mod:`~benchmark.server.db` — SQLAlchemy models, engines (SQLite or PostgreSQL) and Alembic migrations.
- :mod:`~benchmark.server.services` — every rule (accounts, quotas, visibility, queue, leaderboards),
  as plain functions shared by the web app, the CLI and the worker.
- :mod:`~benchmark.server.worker` — the scoring loop (heartbeats, leases, retries, child processes).
- :mod:`~benchmark.server.storage` — immutable, content-addressed upload storage.

Host guide: ``docs/server.md``.
"""
