# Sourced by .ci/run (bash): a throwaway PostgreSQL server for the database tests.
#
# Installs Debian's postgresql package when its server binaries are missing (idempotent: nothing is
# installed when they are there), then starts an unprivileged cluster in a temporary folder on
# 127.0.0.1 and a free port, and exports its URL as TGLD_TEST_PG_URL (with TGLD_TEST_PG_REQUIRED=1,
# so that the PostgreSQL variants of the tests fail instead of skipping). `tgld_pg_stop` stops it
# and removes the folder (.ci/run calls it on exit). Any failure to come up returns non-zero, and
# .ci/run (set -e) fails with it.
#
# initdb refuses to run as root: as root the cluster runs as the `postgres` system user (the Debian
# package creates it), otherwise as the calling user. fsync is off: the cluster lives for one run.

tgld_pg_bindir() {
    local d
    d=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1)
    [ -n "$d" ] && [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && echo "$d"
}

tgld_pg_install() {
    if [ -n "$(tgld_pg_bindir)" ]; then
        return 0
    fi
    echo "installing Debian's postgresql for the database tests"
    local sudo=""
    if [ "$(id -u)" != 0 ]; then sudo="sudo"; fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq postgresql >/dev/null
    # Debian's package starts its own cluster on 5432; the tests use their own, so leave it alone.
    [ -n "$(tgld_pg_bindir)" ] || { echo "postgresql installed, but no initdb under /usr/lib/postgresql" >&2; return 1; }
}

# Run a command as the cluster's owner.
tgld_pg_as_owner() {
    if [ "$(id -u)" = 0 ]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

tgld_pg_start() {
    tgld_pg_install || return 1
    local bin port pw
    bin=$(tgld_pg_bindir)
    TGLD_PG_DIR=$(mktemp -d /tmp/tgld-ci-pg.XXXXXX)
    chmod 700 "$TGLD_PG_DIR"
    if [ "$(id -u)" = 0 ]; then
        id postgres >/dev/null 2>&1 || { echo "no postgres user to run the cluster as" >&2; return 1; }
        chown postgres: "$TGLD_PG_DIR"
    fi
    port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    pw=$(python3 -c 'import secrets; print(secrets.token_hex(16))')
    tgld_pg_as_owner sh -c "umask 077; printf '%s\n' '$pw' > '$TGLD_PG_DIR/pwfile'"
    tgld_pg_as_owner "$bin/initdb" -D "$TGLD_PG_DIR/data" -U tgld --pwfile="$TGLD_PG_DIR/pwfile" \
        --auth=scram-sha-256 -E UTF8 --locale=C.UTF-8 >"$TGLD_PG_DIR/initdb.log" 2>&1 \
        || { cat "$TGLD_PG_DIR/initdb.log" >&2; return 1; }
    rm -f "$TGLD_PG_DIR/pwfile"
    tgld_pg_as_owner "$bin/pg_ctl" -D "$TGLD_PG_DIR/data" -l "$TGLD_PG_DIR/server.log" -w -t 60 \
        -o "-c listen_addresses=127.0.0.1 -p $port -k $TGLD_PG_DIR -c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=200" \
        start >/dev/null || { cat "$TGLD_PG_DIR/server.log" >&2; return 1; }
    PGPASSWORD="$pw" "$bin/pg_isready" -q -h 127.0.0.1 -p "$port" -U tgld -d postgres -t 30 \
        || { echo "PostgreSQL did not come up on 127.0.0.1:$port" >&2; cat "$TGLD_PG_DIR/server.log" >&2; return 1; }
    export TGLD_TEST_PG_URL="postgresql+psycopg://tgld:$pw@127.0.0.1:$port/postgres"
    export TGLD_TEST_PG_REQUIRED=1
    echo "PostgreSQL $("$bin/postgres" --version | sed -n "s/^postgres (PostgreSQL) \([^ ]*\).*/\1/p") on 127.0.0.1:$port (cluster in $TGLD_PG_DIR)"
}

tgld_pg_stop() {
    [ -n "${TGLD_PG_DIR:-}" ] && [ -d "$TGLD_PG_DIR" ] || return 0
    local bin
    bin=$(tgld_pg_bindir)
    tgld_pg_as_owner "$bin/pg_ctl" -D "$TGLD_PG_DIR/data" -m fast -w -t 30 stop >/dev/null 2>&1 || true
    rm -rf "$TGLD_PG_DIR"
}
