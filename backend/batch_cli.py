"""``python -m backend batch CLIP... -o OUT_ROOT [--list FILE] [--workers N] [--ray auto|ADDRESS]``."""

import argparse
import signal
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.usage = "%(prog)s CLIP... -o OUT_ROOT [--list FILE] [--workers N | --ray auto|ADDRESS] [settings...]"
    p.add_argument("clips", nargs="*", metavar="CLIP", help="capture folders or videos (any supported format)")
    p.add_argument("-o", "--output", required=True,
                   help="folder that gets one scene folder per clip (OUT_ROOT/<clip name>/) and batch_summary.json")
    p.add_argument("--list", dest="list_file", metavar="FILE",
                   help="text file of more clips, one path a line (relative to the file's folder; # comments)")
    p.add_argument("--workers", type=int, default=1, help="clips reconstructed at once in local worker processes")
    p.add_argument("--ray", metavar="auto|ADDRESS",
                   help="run each clip as a task on an existing Ray cluster (auto: the one `ray start` began "
                        "on this machine, or RAY_ADDRESS); nodes must share the clips' and OUT_ROOT's paths")
    p.add_argument("--gt-perception", action="store_true",
                   help="benchmark captures: ground-truth instances instead of perception")
    config.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    from backend import config
    from backend.batch import BatchProgress, clips_from, run_batch, summary_table
    from backend.errors import Cancelled, Fire3DError
    from backend.job import CancelToken, stop_on_signals
    from backend.settings import to_dict

    settings = config.from_arguments(args, {"perception": {"engine": "ground_truth"}} if args.gt_perception else None)
    clips = clips_from(args.clips, args.list_file)
    progress = BatchProgress(len(clips))
    token = CancelToken()

    def events(kind: str, name: str, data: dict) -> None:
        token.check()  # a signal a library swallowed still stops the batch: no clip handed out after it
        progress(kind, name, data)

    try:
        with stop_on_signals(token):  # SIGTERM/SIGHUP unwind like Ctrl-C: workers stopped, partials removed
            results = run_batch(clips, args.output, to_dict(settings), workers=args.workers, ray_address=args.ray,
                                events=events)
            token.check()  # one swallowed after the last event: the exit status still says so
    except (KeyboardInterrupt, Cancelled) as exc:
        progress.close()
        signum = getattr(exc, "signum", None) or signal.SIGINT
        what = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        print(f"cancelled ({what}): finished scenes are kept, the clips that were running left "
              "nothing behind; run the same command again to go on.", file=sys.stderr)
        return 128 + signum
    finally:
        progress.close()
    print(summary_table(results))
    failed = [r for r in results if r.status == "failed"]
    print(f"summary: {args.output}/batch_summary.json")
    if failed:
        raise Fire3DError(f"{len(failed)} of {len(results)} clips failed (see the table above); fix them and run "
                          "the same command again: finished clips are skipped.")
    return 0
