#!/usr/bin/env bash
# A one-node SLURM cluster on loopback, with accounting (munged + MariaDB + slurmdbd + slurmctld +
# slurmd), for Snakemake's SLURM executor plugin. Needs root and Debian's packages (installed here
# when missing). See scripts/slurm-local.md.
#
#   scripts/slurm-local.sh start    start it (idempotent); prints `export SLURM_CONF=...` on stdout
#   scripts/slurm-local.sh stop     cancel its jobs, stop every daemon it started, check none is left
#   scripts/slurm-local.sh status   print running/partial/stopped (exit 0 only when running)
#   scripts/slurm-local.sh env      print the `export SLURM_CONF=...` line
#
# Everything (configs, state, logs, sockets, the database) lives in $SLURM_LOCAL_DIR
# (default /tmp/lego-slurm). The one thing outside it is the symlink /etc/slurm/slurm.conf -> the
# cluster's slurm.conf: the plugin's job step strips SLURM_CONF before its inner `srun`, which then
# reads Debian's compiled-in default path. `stop` removes that symlink again.
# Messages go to stderr, one line per step; a failure is one line naming what failed and its log,
# exit 1 (start stops what it started before it exits, unless SLURM_LOCAL_KEEP_ON_FAILURE=1).
set -u -o pipefail

DIR=${SLURM_LOCAL_DIR:-/tmp/lego-slurm}
CLUSTER=${SLURM_LOCAL_CLUSTER:-lego}
ACCOUNT=${SLURM_LOCAL_ACCOUNT:-lego}
DB_PORT=${SLURM_LOCAL_DB_PORT:-13306}
CTLD_PORT=${SLURM_LOCAL_CTLD_PORT:-6817}
SLURMD_PORT=${SLURM_LOCAL_SLURMD_PORT:-6818}
DBD_PORT=${SLURM_LOCAL_DBD_PORT:-6819}
PACKAGES="slurmctld slurmd slurm-client slurmdbd munge mariadb-server"

CONF=$DIR/etc/slurm.conf
DBD_CONF=$DIR/etc/slurmdbd.conf
ETC_LINK=/etc/slurm/slurm.conf
LOG=$DIR/log
MUNGE_SOCK=$DIR/munge/munge.socket.2
MYSQL_SOCK=$DIR/mysql/mysqld.sock
NODE=$(hostname -s)
export SLURM_CONF=$CONF

# pid file and log of each daemon
declare -A PIDFILE=(
  [munged]=$DIR/munge/munged.pid [mariadbd]=$DIR/mysql/mysqld.pid [slurmdbd]=$DIR/run/slurmdbd.pid
  [slurmctld]=$DIR/run/slurmctld.pid [slurmd]=$DIR/run/slurmd.pid)
declare -A LOGFILE=(
  [munged]=$DIR/munge/munged.log [mariadbd]=$DIR/mysql/mysqld.log [slurmdbd]=$LOG/slurmdbd.log
  [slurmctld]=$LOG/slurmctld.log [slurmd]=$LOG/slurmd.log)
DAEMONS="munged mariadbd slurmdbd slurmctld slurmd"   # start order; stop is the reverse

say() { echo "slurm-local: $*" >&2; }

# One line naming what failed, then (on start) stop what is up and exit 1.
STARTING=0
fail() {
  say "FAILED: $*"
  if [ "$STARTING" = 1 ] && [ "${SLURM_LOCAL_KEEP_ON_FAILURE:-0}" != 1 ]; then
    STARTING=0
    say "stopping what was started (SLURM_LOCAL_KEEP_ON_FAILURE=1 keeps it)"
    do_stop >/dev/null 2>&1 || true
  fi
  exit 1
}

# pid of daemon $1 when it runs (from its pid file, checked against /proc), else empty
pid_of() {
  local f=${PIDFILE[$1]:-} p
  [ -n "$f" ] && [ -s "$f" ] || return 0
  p=$(tr -dc 0-9 < "$f")
  [ -n "$p" ] && [ -r "/proc/$p/comm" ] || return 0
  # the pid file may be stale and the pid reused: the process must be that daemon
  case "$(cat "/proc/$p/comm" 2>/dev/null)" in "$1"*) echo "$p" ;; esac
}

# pids of processes named $1 that belong to this cluster: their command line names $DIR or their
# environment has our SLURM_CONF (slurmdbd, slurmstepd)
ours() {
  local p
  for p in $(pgrep -x "$1" 2>/dev/null); do
    if tr '\0' ' ' < "/proc/$p/cmdline" 2>/dev/null | grep -qF "$DIR/" ||
       tr '\0' '\n' < "/proc/$p/environ" 2>/dev/null | grep -qxF "SLURM_CONF=$CONF"; then
      echo "$p"
    fi
  done
}

port_busy() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

# wait_for SECONDS CMD...: poll CMD every 0.5 s
wait_for() {
  local n=$(( $1 * 2 )); shift
  while [ "$n" -gt 0 ]; do "$@" >/dev/null 2>&1 && return 0; sleep 0.5; n=$((n - 1)); done
  return 1
}

# ---------------------------------------------------------------------------------------------
install_packages() {
  local missing="" p
  for p in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
  [ -z "$missing" ] && { say "packages present"; return 0; }
  [ "$(id -u)" = 0 ] || fail "packages missing ($missing ) and not root to install them"
  say "installing$missing (apt-get; log $DIR/apt.log)"
  # no init scripts at install time: where no policy-rc.d forbids them, add one for the install
  local policy_made=0
  if [ ! -e /usr/sbin/policy-rc.d ]; then
    printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d && chmod 755 /usr/sbin/policy-rc.d && policy_made=1
  fi
  local rc=0
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing; } \
    > "$DIR/apt.log" 2>&1 || rc=$?
  [ "$policy_made" = 1 ] && rm -f /usr/sbin/policy-rc.d
  [ "$rc" = 0 ] || fail "apt-get install$missing (log: $DIR/apt.log)"
}

write_configs() {
  # the node as slurmd sees it; RealMemory a little below the real memory
  local facts cpus boards sockets cores threads mem
  facts=$(slurmd -C 2>/dev/null | head -1) || true
  get() { echo "$facts" | tr ' ' '\n' | sed -n "s/^$1=//p"; }
  cpus=$(get CPUs); boards=$(get Boards); sockets=$(get SocketsPerBoard)
  cores=$(get CoresPerSocket); threads=$(get ThreadsPerCore); mem=$(get RealMemory)
  [ -n "$cpus" ] && [ -n "$mem" ] || fail "slurmd -C gave no node facts ('$facts')"
  mem=$(( mem - (mem / 20 > 512 ? mem / 20 : 512) ))
  local defmem=$(( mem / cpus ))

  cat > "$CONF" <<EOF
# written by scripts/slurm-local.sh; state in $DIR
ClusterName=$CLUSTER
SlurmctldHost=$NODE(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCK
CredType=cred/munge
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
# loopback only: each daemon binds its own address (127.0.0.1 above and at NodeName), not every interface
CommunicationParameters=NoInAddrAny,NoCtldInAddrAny
StateSaveLocation=$DIR/spool/ctld
SlurmdSpoolDir=$DIR/spool/d
SlurmctldPidFile=${PIDFILE[slurmctld]}
SlurmdPidFile=${PIDFILE[slurmd]}
SlurmctldLogFile=${LOGFILE[slurmctld]}
SlurmdLogFile=${LOGFILE[slurmd]}
SlurmctldDebug=info
SlurmdDebug=info
# a job's processes are its process group's: an orphan of a killed job (re-parented to init, e.g. the job's inner
# Snakemake deadlocked in its own SIGTERM handler) is still ended at the job's end; linuxproc follows parent pids
# only and left such one running (seen after slurmd was killed mid-job and the job cancelled)
ProctrackType=proctrack/pgid
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
DefMemPerCPU=$defmem
SchedulerType=sched/backfill
ReturnToService=2
# a node whose slurmd stops answering is NOT_RESPONDING after a failed ping (every SlurmdTimeout/3) and DOWN after
# SlurmdTimeout (default 300 s): 30 s, so that a dead slurmd shows in seconds on this one-node cluster
SlurmdTimeout=30
MpiDefault=none
MailProg=/bin/true
# finished jobs stay visible to squeue for 5 min (the plugin's squeue status mode needs >= 120 s)
MinJobAge=300
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$DBD_PORT
# with slurmdbd this names the munge socket for talking to slurmdbd (AuthInfo is not used for it)
AccountingStoragePass=$MUNGE_SOCK
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=30
JobCompType=jobcomp/none
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$cpus Boards=$boards SocketsPerBoard=$sockets CoresPerSocket=$cores ThreadsPerCore=$threads RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF

  # slurmdbd reads slurmdbd.conf next to \$SLURM_CONF; it must be 0600 and owned by SlurmUser
  ( umask 077; cat > "$DBD_CONF" <<EOF
# written by scripts/slurm-local.sh
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCK
DbdHost=localhost
DbdAddr=127.0.0.1
DbdPort=$DBD_PORT
# not every interface: the address this host's name resolves to (127.0.0.1 where /etc/hosts says so)
CommunicationParameters=NoInAddrAny
SlurmUser=root
LogFile=${LOGFILE[slurmdbd]}
PidFile=${PIDFILE[slurmdbd]}
DebugLevel=info
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$DB_PORT
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
EOF
  )
  chmod 600 "$DBD_CONF"
  say "configs written ($CONF: $NODE, CPUs=$cpus, RealMemory=${mem}M)"
}

link_etc_conf() {
  mkdir -p /etc/slurm
  if [ -L "$ETC_LINK" ] && [ "$(readlink "$ETC_LINK")" = "$CONF" ]; then return 0; fi
  if [ -e "$ETC_LINK" ] || [ -L "$ETC_LINK" ]; then
    fail "$ETC_LINK exists and is not this cluster's (it points to '$(readlink "$ETC_LINK")'); jobs' inner srun would read it: move it away"
  fi
  ln -s "$CONF" "$ETC_LINK" || fail "cannot symlink $ETC_LINK -> $CONF"
  say "linked $ETC_LINK -> $CONF"
}

start_munged() {
  [ -n "$(pid_of munged)" ] && { say "munged already running"; return 0; }
  mkdir -p "$DIR/munge" && chmod 755 "$DIR/munge"   # munged wants its socket dir traversable by all
  if [ ! -s "$DIR/munge/munge.key" ]; then
    ( umask 077; mungekey -c -k "$DIR/munge/munge.key" -b 1024 2>/dev/null ||
      dd if=/dev/urandom of="$DIR/munge/munge.key" bs=128 count=1 status=none ) ||
      fail "cannot make the munge key $DIR/munge/munge.key"
  fi
  chmod 600 "$DIR/munge/munge.key"
  munged --socket="$MUNGE_SOCK" --key-file="$DIR/munge/munge.key" --log-file="${LOGFILE[munged]}" \
    --pid-file="${PIDFILE[munged]}" --seed-file="$DIR/munge/munged.seed" </dev/null >/dev/null 2>&1 9>&- ||
    fail "munged did not start (log: ${LOGFILE[munged]})"
  wait_for 10 sh -c "munge -n -S '$MUNGE_SOCK' | unmunge -S '$MUNGE_SOCK'" ||
    fail "munged does not answer on $MUNGE_SOCK (log: ${LOGFILE[munged]})"
  say "munged started (socket $MUNGE_SOCK)"
}

mysql_root() { mariadb --no-defaults -S "$MYSQL_SOCK" -uroot "$@"; }

start_mariadb() {
  if [ -z "$(pid_of mariadbd)" ]; then
    mkdir -p "$DIR/mysql"
    if [ ! -d "$DIR/mysql/data/mysql" ]; then
      mariadb-install-db --no-defaults --user=root --datadir="$DIR/mysql/data" \
        --auth-root-authentication-method=socket --skip-test-db > "$DIR/mysql/install.log" 2>&1 ||
        fail "mariadb-install-db (log: $DIR/mysql/install.log)"
    fi
    port_busy "$DB_PORT" && fail "port $DB_PORT (MariaDB) is in use by another process (set SLURM_LOCAL_DB_PORT)"
    setsid mariadbd --no-defaults --user=root --datadir="$DIR/mysql/data" --socket="$MYSQL_SOCK" \
      --pid-file="${PIDFILE[mariadbd]}" --log-error="${LOGFILE[mariadbd]}" \
      --bind-address=127.0.0.1 --port="$DB_PORT" --skip-name-resolve \
      --innodb-buffer-pool-size=128M --innodb-lock-wait-timeout=900 --innodb-log-file-size=64M \
      </dev/null >>"${LOGFILE[mariadbd]}" 2>&1 9>&- &
    wait_for 60 mariadb-admin --no-defaults -S "$MYSQL_SOCK" -uroot ping ||
      fail "mariadbd did not come up (log: ${LOGFILE[mariadbd]})"
    say "mariadb started (127.0.0.1:$DB_PORT, socket $MYSQL_SOCK)"
  else
    say "mariadb already running"
  fi
  mysql_root -e "CREATE DATABASE IF NOT EXISTS slurm_acct_db;
    CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY 'slurm';
    CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
    GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';
    GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';" 2>>"${LOGFILE[mariadbd]}" ||
    fail "creating the slurm database user (log: ${LOGFILE[mariadbd]})"
}

start_slurmdbd() {
  [ -n "$(pid_of slurmdbd)" ] && { say "slurmdbd already running"; return 0; }
  port_busy "$DBD_PORT" && fail "port $DBD_PORT (slurmdbd) is in use by another process (set SLURM_LOCAL_DBD_PORT)"
  slurmdbd </dev/null >>"${LOGFILE[slurmdbd]}" 2>&1 9>&- || fail "slurmdbd did not start (log: ${LOGFILE[slurmdbd]})"
  wait_for 60 sacctmgr -n list cluster || fail "slurmdbd does not answer sacctmgr (log: ${LOGFILE[slurmdbd]})"
  say "slurmdbd started (localhost:$DBD_PORT)"
}

register_accounts() {
  local out
  sacctmgr -n -P list cluster format=cluster | grep -qx "$CLUSTER" ||
    { out=$(sacctmgr -i add cluster "$CLUSTER" 2>&1) || fail "sacctmgr add cluster: $out (log: ${LOGFILE[slurmdbd]})"; }
  sacctmgr -n -P list account format=account | grep -qx "$ACCOUNT" ||
    { out=$(sacctmgr -i add account "$ACCOUNT" Cluster="$CLUSTER" Description=lego Organization=lego 2>&1) ||
      fail "sacctmgr add account: $out (log: ${LOGFILE[slurmdbd]})"; }
  local user=$(id -un)
  sacctmgr -n -P list association cluster="$CLUSTER" account="$ACCOUNT" user="$user" format=user | grep -qx "$user" ||
    { out=$(sacctmgr -i add user "$user" Account="$ACCOUNT" DefaultAccount="$ACCOUNT" Cluster="$CLUSTER" 2>&1) ||
      fail "sacctmgr add user: $out (log: ${LOGFILE[slurmdbd]})"; }
  say "accounting: cluster $CLUSTER, account $ACCOUNT, user $user"
}

start_slurmctld() {
  [ -n "$(pid_of slurmctld)" ] && { say "slurmctld already running"; return 0; }
  port_busy "$CTLD_PORT" && fail "port $CTLD_PORT (slurmctld) is in use by another process (set SLURM_LOCAL_CTLD_PORT)"
  slurmctld -f "$CONF" </dev/null >>"${LOGFILE[slurmctld]}" 2>&1 9>&- || fail "slurmctld did not start (log: ${LOGFILE[slurmctld]})"
  wait_for 30 scontrol ping || fail "slurmctld does not answer scontrol ping (log: ${LOGFILE[slurmctld]})"
  say "slurmctld started (127.0.0.1:$CTLD_PORT)"
}

start_slurmd() {
  [ -n "$(pid_of slurmd)" ] && { say "slurmd already running"; return 0; }
  port_busy "$SLURMD_PORT" && fail "port $SLURMD_PORT (slurmd) is in use by another process (set SLURM_LOCAL_SLURMD_PORT)"
  slurmd -f "$CONF" -N "$NODE" </dev/null >>"${LOGFILE[slurmd]}" 2>&1 9>&- || fail "slurmd did not start (log: ${LOGFILE[slurmd]})"
  say "slurmd started (node $NODE)"
}

node_state() { sinfo -h -n "$NODE" -o %T 2>/dev/null | head -1; }
node_idle() { case "$(node_state)" in idle|mixed|allocated) return 0 ;; *) return 1 ;; esac; }

wait_ready() {
  if ! wait_for 30 node_idle; then
    # a node left drained/down by an earlier run: resume it once
    scontrol update NodeName="$NODE" State=RESUME >/dev/null 2>&1 || true
    wait_for 30 node_idle ||
      fail "node $NODE is '$(node_state)', not idle (logs: ${LOGFILE[slurmd]}, ${LOGFILE[slurmctld]})"
  fi
  wait_for 30 sacct -n -X -S now || fail "sacct does not answer (log: ${LOGFILE[slurmdbd]})"
  say "ready: node $NODE $(node_state), partition debug, sacct answers"
}

all_running() { local d; for d in $DAEMONS; do [ -n "$(pid_of "$d")" ] || return 1; done; }

# every TCP socket our slurmctld, slurmd and slurmdbd listen on is on loopback (`ss -ltnp`), else one line and exit 1
check_loopback() {
  command -v ss >/dev/null 2>&1 || { say "ss not found: loopback-only listening not checked"; return 0; }
  local d p wide=""
  for d in slurmdbd slurmctld slurmd; do
    p=$(pid_of "$d"); [ -n "$p" ] || continue
    wide+=$(ss -Hltnp 2>/dev/null | grep -F "pid=$p," | awk -v d="$d" '$4 !~ /^(127\.0\.0\.1|\[::1\]):/ {printf " %s on %s", d, $4}')
  done
  [ -z "$wide" ] || fail "listening beyond loopback:$wide (expected 127.0.0.1 only: \`hostname -s\` must resolve to 127.0.0.1 for slurmdbd, see /etc/hosts)"
  say "listening on loopback only (slurmctld :$CTLD_PORT, slurmd :$SLURMD_PORT, slurmdbd :$DBD_PORT)"
}

do_start() {
  [ "$(id -u)" = 0 ] || fail "must run as root (SlurmUser=root, daemons, apt-get)"
  mkdir -p "$DIR" && chmod 755 "$DIR" || fail "cannot create $DIR"
  exec 9>"$DIR/.lock"; flock -w 300 9 || fail "another slurm-local.sh holds $DIR/.lock"
  if all_running && scontrol ping >/dev/null 2>&1 && node_idle; then
    say "already running (state in $DIR)"
    echo "export SLURM_CONF=$CONF"
    return 0
  fi
  local t0=$SECONDS
  STARTING=1
  install_packages
  mkdir -p "$DIR/etc" "$LOG" "$DIR/run" "$DIR/spool/ctld" "$DIR/spool/d" || fail "cannot create dirs in $DIR"
  [ -n "$(pid_of slurmctld)" ] || write_configs
  link_etc_conf
  start_munged
  start_mariadb
  start_slurmdbd
  register_accounts
  start_slurmctld
  start_slurmd
  wait_ready
  check_loopback
  STARTING=0
  say "started in $((SECONDS - t0)) s; use: export SLURM_CONF=$CONF"
  echo "export SLURM_CONF=$CONF"
}

# stop_daemon NAME: TERM, wait up to 30 s, then KILL
stop_daemon() {
  local d=$1 p n
  p="$(pid_of "$d") $(ours "$d")"
  p=$(echo $p | tr ' ' '\n' | sort -u | tr '\n' ' ')
  [ -n "${p// /}" ] || return 0
  kill -TERM $p 2>/dev/null
  for n in $(seq 60); do
    local alive=""; for q in $p; do [ -d "/proc/$q" ] && alive="$alive $q"; done
    [ -z "$alive" ] && { say "$d stopped"; return 0; }
    sleep 0.5
  done
  say "$d did not stop on TERM in 30 s; killing$alive"
  kill -KILL $alive 2>/dev/null; sleep 1
}

do_stop() {
  # its jobs first, so that no slurmstepd or job process outlives slurmd
  if [ -n "$(pid_of slurmctld)" ] && scontrol ping >/dev/null 2>&1; then
    local jobs; jobs=$(squeue -h -o %i 2>/dev/null | tr '\n' ' ')
    if [ -n "${jobs// /}" ]; then
      say "cancelling jobs $jobs"
      scancel $jobs 2>/dev/null
      wait_for 30 sh -c '[ -z "$(squeue -h -o %i 2>/dev/null)" ]' || true
    fi
  fi
  local d
  for d in slurmd slurmctld slurmdbd mariadbd munged; do stop_daemon "$d"; done
  stop_daemon slurmstepd
  [ -L "$ETC_LINK" ] && [ "$(readlink "$ETC_LINK")" = "$CONF" ] && rm -f "$ETC_LINK"
  local left=""
  for d in slurmd slurmctld slurmdbd slurmstepd mariadbd munged; do
    for p in $(ours "$d") $(pid_of "$d" 2>/dev/null); do left="$left $d:$p"; done
  done
  [ -z "$left" ] || { say "FAILED: still running after stop:$left"; return 1; }
  say "stopped (nothing of $DIR left running)"
}

do_status() {
  local d p n=0 total=0 line=""
  for d in $DAEMONS; do
    total=$((total + 1)); p=$(pid_of "$d")
    if [ -n "$p" ]; then n=$((n + 1)); line="$line $d=$p"; else line="$line $d=down"; fi
  done
  if [ "$n" = "$total" ]; then
    echo "running ($DIR):$line; node $NODE: $(node_state)"; echo "export SLURM_CONF=$CONF"; return 0
  elif [ "$n" = 0 ]; then echo "stopped ($DIR)"; return 1
  else echo "partial ($DIR):$line"; return 1
  fi
}

case "${1:-}" in
  start) do_start ;;
  stop) do_stop ;;
  status) do_status ;;
  env) echo "export SLURM_CONF=$CONF" ;;
  *) echo "usage: $0 start|stop|status|env   (state in \${SLURM_LOCAL_DIR:-/tmp/lego-slurm})" >&2; exit 2 ;;
esac
