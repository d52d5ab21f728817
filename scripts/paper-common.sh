# Shared by scripts/paper-victims, scripts/paper-adversaries and
# scripts/paper-defences: the long paper-scale trainings, stopped and resumed
# over several days on a small machine. Each runs in $RUNS/<name> (default
# RUNS=runs); its committed state is a folder of assets/ holding the newest
# checkpoint with its sidecar, `latest` and log.csv, from which a resume
# gives the same bits as an unbroken run.

RUNS=${RUNS:-runs}
THREADS=${THREADS:-1}
repro=target/release/repro

die() { echo "$(basename "$0"): $*" >&2; exit 2; }
terrain_ok() { case "$1" in flat|hill|obstacle) ;; *) die "unknown terrain '$1' (flat, hill, obstacle)";; esac; }

# resume_from OUT SAVED: prints --resume when there is a checkpoint to resume
# from, first copying the committed state in SAVED into OUT if OUT has none.
resume_from() {
    local out=$1 saved=$2
    if [ -f "$out/ckpt/latest" ]; then
        echo --resume
    elif [ -f "$saved/latest" ]; then
        mkdir -p "$out/ckpt"
        cp "$saved"/iter-*.safetensors "$saved"/iter-*.safetensors.sha256 "$saved/latest" "$out/ckpt/"
        cp "$saved/log.csv" "$out/log.csv"
        echo --resume
    fi
}

# save_state OUT SAVED: the newest checkpoint of OUT (with its sidecar and
# `latest`) replaces the one in SAVED, with the log up to that checkpoint (a
# resume rewrites the rows after it). Prints the checkpoint's iteration.
save_state() {
    local out=$1 saved=$2 newest n
    [ -f "$out/ckpt/latest" ] || die "$out has no checkpoint"
    newest=$(cat "$out/ckpt/latest")
    mkdir -p "$saved"
    rm -f "$saved"/iter-*.safetensors "$saved"/iter-*.safetensors.sha256
    cp "$out/ckpt/$newest" "$out/ckpt/$newest.sha256" "$out/ckpt/latest" "$saved/"
    n=$((10#$(echo "$newest" | tr -dc 0-9)))
    head -n $((n + 1)) "$out/log.csv" >"$saved/log.csv"
    echo "$n"
}

# status NAME ITERATIONS [COMMAND]: iterations logged so far by each
# terrain's training (its running log, else the committed one in
# `saved_dir TERRAIN`, which the calling script defines), and what COMMAND
# prints of that log.
status() {
    local name=$1 iterations=$2 extra=${3:-} t log
    for t in flat hill obstacle; do
        for log in "$RUNS/paper-$name-$t/log.csv" "$(saved_dir "$t")/log.csv"; do
            [ -f "$log" ] || continue
            echo "$t ($log): $(($(wc -l <"$log") - 1)) of $iterations iterations${extra:+; $($extra "$log" || true)}"
            break
        done
    done
}

# publish SRC DST: copies a finished training's result file to DST, with its
# sidecar renamed (a sidecar names its file), after checking SRC against it.
publish() {
    local src=$1 dst=$2 sha
    sha=$(cut -d' ' -f1 <"$src.sha256")
    [ "$(sha256sum "$src" | cut -d' ' -f1)" = "$sha" ] || die "$src does not match its sidecar"
    mkdir -p "$(dirname "$dst")"
    cp "$src" "$dst"
    echo "$sha  $(basename "$dst")" >"$dst.sha256"
    echo "$(basename "$0"): published $dst (sha256 $sha)"
}
