# PostgreSQL for the second run of the HTTP suite (AORTA_SSM_TEST_DATABASE_URL): the server at
# 127.0.0.1:5432 when one answers (development and CI machines run one: trust auth, user
# postgres, database `test`); otherwise Debian's `postgresql` is installed and its cluster
# started with trust authentication on loopback. Each test server makes its own schema.
pg_host=127.0.0.1
pg_port=5432
pg_ready() { pg_isready -q -h "$pg_host" -p "$pg_port" 2>/dev/null; }
if ! command -v pg_isready >/dev/null || ! pg_ready; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    if ! command -v pg_ctlcluster >/dev/null; then
        echo "installing Debian's postgresql"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends postgresql
    fi
    pg_version="$(ls /etc/postgresql | sort -V | tail -n1)"
    [ -n "$pg_version" ] || { echo "postgresql installed without a cluster"; return 1; }
    hba="/etc/postgresql/$pg_version/main/pg_hba.conf"
    if ! $SUDO grep -q '^host all all 127.0.0.1/32 trust' "$hba"; then
        # Trust on loopback only, first so it wins over the packaged md5/scram lines.
        $SUDO sed -i '1i host all all 127.0.0.1/32 trust\nhost all all ::1/128 trust' "$hba"
    fi
    $SUDO pg_ctlcluster "$pg_version" main start 2>/dev/null \
        || $SUDO pg_ctlcluster "$pg_version" main reload
    for _ in $(seq 1 30); do pg_ready && break; sleep 1; done
    pg_ready || { echo "PostgreSQL did not start on $pg_host:$pg_port"; return 1; }
fi
if ! psql -h "$pg_host" -p "$pg_port" -U postgres -d test -Atqc 'SELECT 1' >/dev/null 2>&1; then
    psql -h "$pg_host" -p "$pg_port" -U postgres -d postgres -qc 'CREATE DATABASE test' \
        || { echo "cannot create the database test"; return 1; }
fi
export AORTA_SSM_CI_DATABASE_URL="postgres://postgres@$pg_host:$pg_port/test"
echo "PostgreSQL for the tests: $AORTA_SSM_CI_DATABASE_URL"
