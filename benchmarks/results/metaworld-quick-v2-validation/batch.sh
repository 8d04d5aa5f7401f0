# args: tag noise K sims depth every epochs + task:sigma pairs
tag=$1; noise=$2; K=$3; sims=$4; depth=$5; every=$6; ep=$7; shift 7
for ts in "$@"; do python /tmp/v/val.py ${ts%%:*} ${ts##*:} $noise $K $sims $depth $every $ep $tag >> /tmp/v/val_$tag.jsonl 2>>/tmp/v/err_$tag.txt; done
