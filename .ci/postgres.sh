#!/usr/bin/env bash
# Install (if needed) and start a PostgreSQL server on loopback for the distributed-tuning test.
# Prints the storage URL on its last line.  Debian's package; runs as root (CI and sessions are root).
set -euo pipefail
if ! ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1; then
  apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
version=$(ls /usr/lib/postgresql | sort -n | tail -n 1)
if ! pg_lsclusters -h 2>/dev/null | grep -q "^$version main"; then
  pg_createcluster "$version" main >/dev/null
fi
pg_ctlcluster "$version" main start 2>/dev/null || true
for _ in $(seq 1 30); do
  pg_isready -h 127.0.0.1 -q && break
  sleep 1
done
su postgres -c "psql -q -tc \"SELECT 1 FROM pg_roles WHERE rolname = 'workbench'\" | grep -q 1 || psql -q -c \"CREATE ROLE workbench LOGIN PASSWORD 'workbench'\"" >/dev/null
# CREATEDB: the concurrency test starts its workers on a database it has just created
su postgres -c "psql -q -c \"ALTER ROLE workbench CREATEDB\"" >/dev/null
su postgres -c "psql -q -tc \"SELECT 1 FROM pg_database WHERE datname = 'workbench_ci'\" | grep -q 1 || createdb -O workbench workbench_ci" >/dev/null
echo "postgresql://workbench:workbench@127.0.0.1:5432/workbench_ci"
