# TGLD Lab: the app on its embedded SQLite database by default (`docker compose up`).
# PostgreSQL: `docker compose --profile postgres up`, with both of these in .env:
#   POSTGRES_PASSWORD=<a secret>
#   TGLD_DATABASE_URL=postgresql+psycopg://tgld:<the same secret, URL-encoded>@db:5432/tgld
# The profile refuses to start, saying why, when the app would not use it (TGLD_DATABASE_URL unset or
# not pointing at the db service) or when the password is missing: never an app left silently on
# SQLite beside a running PostgreSQL. No ${VAR:?...} here: Compose interpolates the whole file,
# profiles or not, so one would stop the default SQLite `docker compose up` as well.
#
# The app listens on 0.0.0.0 inside the container (so the port mapping
# reaches it); the mapping binds only the host's loopback. Each participant
# session's viser view listens on the container's 127.0.0.1 only
# (TGLD_VISER_PORT_BASE and up); browsers reach it through the app's own
# token-checked proxy (/view/{token}/{role}/ws), so no view port is mapped.
name: tgld-lab

services:
  app:
    image: tgld-lab:latest
    build:
      context: .
      dockerfile_inline: |
        FROM python:3.11-slim
        WORKDIR /app
        COPY pyproject.toml constraints.txt README.md ./
        COPY tgld ./tgld
        COPY server ./server
        COPY web_ui ./web_ui
        COPY questionnaires ./questionnaires
        COPY data/scenarios ./data/scenarios
        COPY data/protocols ./data/protocols
        COPY data/models ./data/models
        # The synthetic populations (tgld simulate) and the paper's reported values (paper_fidelity
        # on tgld analyze and /admin/analysis).
        COPY data/populations ./data/populations
        COPY data/paper ./data/paper
        COPY alembic.ini ./
        # torch is pinned in constraints.txt; the CPU index keeps pip off the multi-GB CUDA build.
        # psycopg comes from pyproject's `postgres` extra (>=3.2); -c constraints.txt holds it at the
        # pinned 3.3.9, like every other dependency (it used to be a second, unpinned spec here).
        # Editable (-e): the code finds data/ (scenarios, protocols, model weights) beside its
        # packages in /app; a regular install would look for it in site-packages, where it is not.
        RUN pip install --no-cache-dir -c constraints.txt \
              --extra-index-url https://download.pytorch.org/whl/cpu -e ".[postgres]"
        EXPOSE 8000
        CMD ["tgld", "serve"]
    environment:
      TGLD_HOST: 0.0.0.0
      TGLD_PORT: "8000"
      # Embedded SQLite on the named volume unless .env sets it (the postgres profile requires that).
      TGLD_DATABASE_URL: ${TGLD_DATABASE_URL:-sqlite:////app/data/db/tgld.db}
      TGLD_VISER_PORT_BASE: "8100"
      # The study protocol; mount your own file and point at it to change the study without a rebuild.
      TGLD_PROTOCOL_PATH: ${TGLD_PROTOCOL_PATH:-/app/data/protocols/default.yaml}
      # Set a real secret here or in .env; unset, one is generated and printed in the log on first start.
      TGLD_ADMIN_PASSWORD: ${TGLD_ADMIN_PASSWORD:-}
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - tgld-data:/app/data/db
    depends_on:
      db:
        condition: service_healthy
        required: false        # only with the postgres profile (Compose >= 2.20)
    stop_signal: SIGINT        # the lifespan flushes every buffered row on Ctrl-C / SIGINT
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5
    restart: unless-stopped

  # Optional: `docker compose --profile postgres up` (see the top of this file for .env). Before
  # PostgreSQL starts, the entrypoint checks that the app will use it and that there is a password; if
  # not it exits with the reason, and the app, which waits for this service to be healthy, does not start.
  db:
    image: postgres:16
    profiles: ["postgres"]
    entrypoint:
      - sh
      - -c
      - |
        case "$${TGLD_DATABASE_URL}" in
          postgresql*@db:5432/tgld|postgresql*@db:5432/tgld\?*|postgresql*@db/tgld) ;;
          *)
            echo "the postgres profile needs TGLD_DATABASE_URL=postgresql+psycopg://tgld:<POSTGRES_PASSWORD>@db:5432/tgld in .env;" >&2
            echo "(it is unset or points elsewhere): without it the app would stay on SQLite beside this database" >&2
            exit 1 ;;
        esac
        if [ -z "$${POSTGRES_PASSWORD}" ]; then
          echo "the postgres profile needs POSTGRES_PASSWORD=<a secret> in .env" >&2
          exit 1
        fi
        exec docker-entrypoint.sh postgres
    environment:
      POSTGRES_USER: tgld
      POSTGRES_DB: tgld
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-}
      # Only for the check above: the URL the app will use (its password is the app's, already in .env).
      TGLD_DATABASE_URL: ${TGLD_DATABASE_URL:-}
    volumes:
      - tgld-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U tgld -d tgld"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

volumes:
  tgld-data:
  tgld-pg:
