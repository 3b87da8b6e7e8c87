#!/usr/bin/env bash
# A one-node Slurm cluster with accounting on this machine, for the tests of the Slurm launcher.
#
#   scripts/slurm_cluster.sh install        # the Debian packages, if missing (needs root and apt)
#   scripts/slurm_cluster.sh start DIR      # munged, MariaDB, slurmdbd, slurmctld, slurmd; configs in DIR
#   scripts/slurm_cluster.sh stop DIR       # stop them by the PIDs they wrote
#
# There is no systemd here, so every daemon is started by hand. Clients find the cluster through
# SLURM_CONF=DIR/slurm.conf (printed by `start`). Accounting (slurmdbd on MariaDB) lets submitit see
# the state of a job that failed without writing a result. MariaDB (run as its own user) keeps its
# PID and log in /run/mysqld.
set -euo pipefail
cmd=${1:?usage: slurm_cluster.sh install|start DIR|stop DIR}
dir=${2:-/tmp/torchbr-slurm}

install_packages() {
  if command -v slurmctld >/dev/null && command -v slurmdbd >/dev/null && command -v munged >/dev/null \
      && command -v mariadbd >/dev/null; then
    return
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge mariadb-server slurmdbd >/dev/null
}

wait_for() {  # wait_for SECONDS DESCRIPTION COMMAND...
  local limit=$1 what=$2; shift 2
  for _ in $(seq $((limit * 4))); do "$@" >/dev/null 2>&1 && return 0; sleep 0.25; done
  echo "slurm_cluster: $what did not come up within $limit s (logs in $dir)" >&2
  return 1
}

start() {
  mkdir -p "$dir"
  dir=$(cd "$dir" && pwd)
  local host cpus mem
  host=$(hostname -s)
  read -r cpus mem < <(slurmd -C | head -1 | sed -E 's/.*CPUs=([0-9]+).*RealMemory=([0-9]+).*/\1 \2/')
  install -d -o munge -g munge /run/munge
  [ -f /etc/munge/munge.key ] || mungekey --create
  if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    su -s /bin/sh munge -c /usr/sbin/munged
    wait_for 10 munged sh -c 'munge -n | unmunge'
  fi
  install -d -o mysql -g mysql /run/mysqld
  [ -d /var/lib/mysql/mysql ] || mariadb-install-db --user=mysql --datadir=/var/lib/mysql >/dev/null
  if ! mariadb -e 'select 1' >/dev/null 2>&1; then
    mariadbd --user=mysql --datadir=/var/lib/mysql --socket=/run/mysqld/mysqld.sock \
      --pid-file=/run/mysqld/torchbr.pid --bind-address=127.0.0.1 --log-error=/run/mysqld/torchbr.log &
    wait_for 30 MariaDB mariadb -e 'select 1'
  fi
  mariadb -e "CREATE DATABASE IF NOT EXISTS slurm_acct_db; CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
              GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost'; FLUSH PRIVILEGES;"
  install -d /var/spool/slurmctld /var/spool/slurmd
  cat > "$dir/slurmdbd.conf" <<CONF
AuthType=auth/munge
DbdHost=localhost
SlurmUser=root
PidFile=$dir/slurmdbd.pid
LogFile=$dir/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
CONF
  chmod 600 "$dir/slurmdbd.conf"
  cat > "$dir/slurm.conf" <<CONF
ClusterName=torchbr
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ReturnToService=2
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF="$dir/slurm.conf"
  slurmdbd
  wait_for 30 slurmdbd sacctmgr -n show cluster
  sacctmgr -i add cluster torchbr >/dev/null 2>&1 || true
  slurmctld
  slurmd
  wait_for 60 "the node" sh -c '[ "$(sinfo -h -o %T | head -1)" = idle ]'
  echo "SLURM_CONF=$SLURM_CONF"
}

stop() {
  local pid
  for file in "$dir/slurmd.pid" "$dir/slurmctld.pid" "$dir/slurmdbd.pid" /run/mysqld/torchbr.pid; do
    if [ -f "$file" ]; then
      pid=$(cat "$file")
      kill "$pid" 2>/dev/null || true
      for _ in $(seq 40); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
      rm -f "$file"
    fi
  done
  if [ -f /run/munge/munged.pid ]; then kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true; fi
}

case "$cmd" in
  install) install_packages ;;
  start) start ;;
  stop) stop ;;
  *) echo "usage: slurm_cluster.sh install|start DIR|stop DIR" >&2; exit 2 ;;
esac
