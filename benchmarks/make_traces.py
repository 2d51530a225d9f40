"""Regenerate the bundled demo trace (deterministic: same file every run)."""

from pathlib import Path

from teledex_rt.link.synth import StreamSpec, synthetic_stream, write_trace

DEMO = StreamSpec(duration=12.0, seed=7, jump_at=7.0, dropout=(9.0, 0.6))

if __name__ == "__main__":
    out = Path(__file__).resolve().parent.parent / "teledex_rt" / "data" / "demo_trace.jsonl"
    write_trace(synthetic_stream(DEMO), out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
