"""Markdown tables of bench/model_bench.py results (rows, ratios, ceilings, footnotes)."""

from __future__ import annotations


def _ms(s):
    return f"{1e3 * s:.1f}" if s is not None else "-"


def _mem(row, mode):
    m = row.get(f"mem_{mode}")
    if not m:
        return "-"
    return "err" if "error" in m else f"{m['peak_mib']:.0f}"


def _gf(row, m):
    return f"{row['gflops'][m]:.1f} ({100 * row['ceiling_fraction'][m]:.0f}%)"


def _x(v):
    return f"{v:.2f}x" if v is not None else "-"


def format_ceilings(ceil: dict) -> str:
    return (f"ceilings ({ceil['threads']} thread(s)): fp32 matmul {ceil['matmul_n']}^3 {ceil['fp32_gflops']:.1f} GFLOP/s, "
            f"bf16 matmul {ceil['bf16_gflops']:.1f} GFLOP/s, copy (clone {ceil['copy_mib']} MiB) {ceil['copy_gbps']:.1f} GB/s")


def format_table(res: dict) -> str:
    hdr = ("| config | image | W/D/heads/L | T | Q | impl | dtype | train ms (a) | train final-loss ms (c) "
           "| offline ms | online ms/frame | online compiled ms/frame (d) "
           "| train peak MiB | offline peak MiB | train GFLOP/s (% ceil) | offline GFLOP/s (% ceil) | online GFLOP/s (% ceil) |")
    lines = [hdr, "|" + "---|" * (hdr.count("|") - 1)]
    for cr in res["configs"]:
        shape = (f"| {cr['config']} | {cr['image']} | {cr['width']}/{cr['depth']}/{cr['heads']}/{cr['lru']} "
                 f"| {cr['T']} | {cr['Q']} ")
        for r in cr["rows"]:
            tf = r.get("train_final_s", r["train_s"] if r["impl"] == "official" else None)
            lines.append(f"{shape}| {r['impl']} | {r['dtype']} | {_ms(r['train_s'])} | {_ms(tf)} | {_ms(r['offline_s'])} "
                         f"| {_ms(r['online_s_per_frame'])} | {_ms(r.get('online_compiled_s_per_frame'))} | {_mem(r, 'train')} | {_mem(r, 'offline')} "
                         f"| {_gf(r, 'train')} | {_gf(r, 'offline')} | {_gf(r, 'online')} |")
        for q in cr["ratios"]:
            lines.append(f"{shape}| **official/ours** (time), **ours/official** (mem) | {q['dtype']} "
                         f"| {_x(q['train_s'])} | {_x(q.get('train_final_s'))} | {_x(q['offline_s'])} "
                         f"| {_x(q['online_s_per_frame'])} | {_x(q.get('online_compiled'))} "
                         f"| {_x(q.get('mem_train'))} | {_x(q.get('mem_offline'))} | | | |")
    return "\n".join(lines)


FOOTNOTES = """\
Times: median of the alternating repetitions (one warm-up each), batch 1. online = ms per frame (median over frames
1..T-1, first call with all queries). Peak MiB: VmHWM after one step in a fresh process minus VmRSS before the model
was built (weights, grads, activations, workspace). GFLOP/s: analytic FLOPs (forward_flops in this file, elementwise
ops not counted; backward = 2x forward, +1 forward with checkpointing) / time; % of the fp32 (bf16 rows: bf16) matmul
ceiling above. Ratios > 1 for time mean ours is faster; < 1 for memory means ours uses less.
(a) train: ours = per-layer loss over depth+1 prediction sets (return_intermediates=True; FLOPs count every head set);
    official = the same tracking_loss on its final outputs only (it has no per-layer outputs), tracks scaled from
    bins to model pixels. Official .train() uses its pscan, whose gradients are wrong; timed as shipped.
(b) correctness guard: ours' float32 offline outputs equal the official's within 1e-3 (asserted before timing).
(c) train final-loss: ours with return_intermediates=False and the loss on the final outputs only, i.e. the
    official's workload (its column repeats the official's train time); the ratio compares like with like.
(d) --compile: ours' online step through torch.compile (inductor C++ kernels; one warm-up pass compiles it, not
    timed), checked against ours' eager online outputs; the ratio is the official's eager time over it."""
