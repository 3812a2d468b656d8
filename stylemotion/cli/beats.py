"""`stylemotion beats`: beats and tempo of a music file (or a beat list), and the
project's synthesised test audio.

    stylemotion beats AUDIO [--json] [--bpm-hint B] [--beats-per-bar N]
    stylemotion beats synth OUT.wav --tempo-map "0:100,20:120" --duration 40 [--kind drums]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from stylemotion.errors import StylemotionError

LIST_SUFFIXES = {".txt", ".csv", ".json", ".tsv", ".lab"}
# Test audio: an hour at most, at rates sound cards play, and no more samples than an
# hour at 48 kHz (mixing takes ~11 bytes a sample: 1.9 GB; an hour at 192 kHz, 7.6 GB).
MAX_SYNTH_DURATION_S = 3600.0
MIN_SYNTH_SR, MAX_SYNTH_SR = 8000, 192000
MAX_SYNTH_SAMPLES = 3600 * 48000


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "beats", help="beats and tempo (map) of a music file; or write test audio",
        description="Track the beats of a music file (WAV, FLAC, OGG, MP3; other formats "
                    "need ffmpeg) and print the tempo, the tempo map (where the tempo "
                    "changes) and the beat times. A .txt/.csv/.json beat list is read "
                    "as is. 'beats synth OUT' writes a click or drum track with a known "
                    "(changing) tempo instead.")
    p.add_argument("items", nargs="+", metavar="AUDIO | synth OUT",
                   help="a music file or beat list; or 'synth' and the file to write")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--bpm-hint", type=float, default=None,
                   help="roughly expected tempo (settles half/double-tempo doubts)")
    p.add_argument("--beats-per-bar", type=int, default=4)
    g = p.add_argument_group("synth")
    g.add_argument("--tempo-map", default=None,
                   help='time_s:bpm pairs, e.g. "0:100,20:120" (synth)')
    g.add_argument("--duration", type=float, default=None, help="seconds (synth)")
    g.add_argument("--kind", choices=("click", "drums"), default="click", help="(synth)")
    g.add_argument("--offset", type=float, default=None,
                   help="first beat in seconds (synth; default the first tempo-map time)")
    g.add_argument("--sr", type=int, default=22050, help="sample rate (synth)")
    g.add_argument("--seed", type=int, default=0, help="noise seed (synth)")
    p.set_defaults(func=run)


def run(args) -> int:
    from stylemotion import beats as B

    items = list(args.items)
    if items[0] == "synth":
        if len(items) != 2:
            raise StylemotionError("usage: stylemotion beats synth OUT.wav --tempo-map "
                                   "\"0:100,20:120\" --duration 40", where="beats synth")
        if args.tempo_map is None or args.duration is None:
            raise StylemotionError("give --tempo-map (e.g. \"0:100,20:120\") and --duration "
                                   "in seconds", where="beats synth")
        # unbounded, --duration 1e5 asked for 16 GiB of samples and --sr 2e9 for 164 GiB;
        # --sr 0 failed in numpy
        if not 0 < args.duration <= MAX_SYNTH_DURATION_S:
            raise StylemotionError(f"--duration must be a number of seconds in (0, "
                                   f"{MAX_SYNTH_DURATION_S:g}] (an hour at most), not "
                                   f"{args.duration:g}", where="beats synth")
        if not MIN_SYNTH_SR <= args.sr <= MAX_SYNTH_SR:
            raise StylemotionError(f"--sr must be a sample rate from {MIN_SYNTH_SR} to "
                                   f"{MAX_SYNTH_SR} Hz (22050, 44100, 48000, ...), not "
                                   f"{args.sr}", where="beats synth")
        if args.duration * args.sr > MAX_SYNTH_SAMPLES:
            raise StylemotionError(f"{args.duration:g} s at {args.sr} Hz is more audio than an "
                                   "hour at 48000 Hz: shorten --duration or lower --sr",
                                   where="beats synth")
        tempo_map = B.parse_tempo_map(args.tempo_map)
        truth = B.synth_clicks(items[1], tempo_map, args.duration, sr=args.sr,
                               kind=args.kind, seed=args.seed, offset_s=args.offset,
                               beats_per_bar=args.beats_per_bar)
        if args.json:
            print(json.dumps({"path": items[1], "kind": args.kind, "duration_s": args.duration,
                              "tempo_map": [list(p) for p in tempo_map],
                              "beats_s": [float(t) for t in truth]}))
        else:
            print(f"wrote {items[1]}: {args.kind}, {args.duration:g} s, {len(truth)} beats, "
                  f"tempo map {args.tempo_map}")
        return 0
    if len(items) != 1:
        raise StylemotionError("give one music file (or 'synth OUT' to write one)",
                               where="beats")
    path = Path(items[0])
    if path.suffix.lower() in LIST_SUFFIXES:
        beats = B.from_list(path, beats_per_bar=args.beats_per_bar)
    else:
        beats = B.from_audio(path, bpm_hint=args.bpm_hint, beats_per_bar=args.beats_per_bar)
        if beats.metadata.get("warning"):
            print(f"stylemotion: warning: {path}: {beats.metadata['warning']}", file=sys.stderr)
    if args.json:
        out = beats.to_dict()
        out["path"] = str(path)
        print(json.dumps(out))
        return 0
    print(f"{path}: {len(beats)} beats, tempo {beats.tempo_bpm:.2f} BPM "
          f"(median), {beats.beats_per_bar} beats per bar, first downbeat at "
          f"{beats.times_s[beats.first_downbeat]:.3f} s")
    print("tempo map:")
    for t, bpm in beats.tempo_map():
        print(f"  from {t:8.3f} s  {bpm:7.2f} BPM")
    print("beats (s):")
    row = []
    for i, t in enumerate(beats.times_s):
        row.append(("*" if beats.is_downbeat(i) else " ") + f"{t:.3f}")
        if len(row) == beats.beats_per_bar * 2:
            print("  " + " ".join(row))
            row = []
    if row:
        print("  " + " ".join(row))
    print("(* downbeat)")
    return 0
