"""``elgain cache``: where the compiled-code cache is, and clearing it."""

from __future__ import annotations

import argparse

from ._common import Output, add_json_flag

ORDER = 90
EXAMPLE = "elgain cache --clear"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cache",
        help="show or clear the cache of compiled model code",
        description=(
            "Generated and compiled model code is cached on disk, keyed by its content, so a "
            "model is compiled once per machine. The directory is $ELGAIN_CACHE_DIR if set, "
            "else $XDG_CACHE_HOME/elgain_opt (default ~/.cache/elgain_opt). Without options "
            "this prints the directory and its size; --clear empties it."
        ),
    )
    p.add_argument("--clear", action="store_true", help="delete every cached library")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> Output:
    from ..numeric.cache import cache_info, clear_cache  # the stage loads when the command runs

    if args.clear:
        removed = clear_cache()
        data = {"cleared": True, **removed}
        text = f"removed {removed['disk_entries']} entries from {removed['directory']}"
    else:
        data = {"cleared": False, **cache_info()}
        text = (f"cache directory {data['directory']}: {data['disk_entries']} compiled "
                f"libraries, {data['disk_bytes']} bytes")
    return Output(data=data, text=text)
