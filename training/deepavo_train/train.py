"""Train the DeepAVO pose network on `deepavo features` exports and write a deepavo-pose
file. The paper's recipe is the default: loss mean(|dp^ - dp|^2 + alpha |dphi^ - dphi|^2)
with alpha = 100, Adam (0.9, 0.99), lr 1e-4 halved every 15 epochs, batch 48, Xavier
init, batch norm, dropout, early stopping on the validation split. `--window K` replaces the
per-pair loss with K x (mean error over K consecutive pairs)^2 per window.

    python3 -m deepavo_train.train --data DIR --train 00,01 --val 02 --out model.safetensors
(run from training/)."""

import argparse
import os
import sys
import time

import numpy as np

import jax
import jax.numpy as jnp
import optax

from . import data, export, model, warmstart


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description="Train the DeepAVO pose network (JAX, CPU).")
    ap.add_argument("--data", required=True, help="folder of `deepavo features` exports")
    ap.add_argument("--train", required=True, help="comma-separated sequence names for training")
    ap.add_argument("--val", required=True, help="comma-separated sequence names for validation")
    ap.add_argument("--out", required=True, help="output .safetensors")
    ap.add_argument("--attention", default="cbam", choices=["cbam", "se", "none"])
    ap.add_argument("--hidden", default="256,64", help="head hidden widths")
    ap.add_argument("--epochs", type=int, default=70)
    ap.add_argument("--batch", type=int, default=48)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--lr-halving", type=int, default=15, help="halve the learning rate every N epochs")
    ap.add_argument("--alpha", type=float, default=100.0)
    ap.add_argument("--window", type=int, default=1,
                    help="loss on the error summed over K consecutive pairs of one sequence: K x (mean error "
                         "over the window)^2, so an error that persists over the window (a missed bend, a scale "
                         "bias) costs K times what the same error costs as frame-to-frame noise; 1 = the "
                         "paper's per-pair loss. A batch is --batch / K windows; validation uses "
                         "non-overlapping windows")
    ap.add_argument("--dropout", type=float, default=0.2)
    ap.add_argument("--patience", type=int, default=10, help="early stopping: epochs without validation gain")
    ap.add_argument("--mirror", action="store_true", help="flow augmentation: random horizontal mirror")
    ap.add_argument("--noise", type=float, default=0.0, help="flow augmentation: Gaussian noise (px) on the pooled flow")
    ap.add_argument("--ema", type=float, default=0.0,
                    help="validate, select and export an exponential moving average of the weights with this "
                         "decay per step (e.g. 0.998; 0 = off; starts from the initial weights). The epoch line's "
                         "train loss is the raw weights', its val loss the average's")
    ap.add_argument("--init", default=None,
                    help="start from this exported file (fine-tuning; same input size, attention and head); "
                         "its folded normalisation is undone with this training set's statistics")
    ap.add_argument("--warm-start", default="none", choices=["none", "linear"],
                    help="linear: start from a ridge regression on box-averaged flow built into the network "
                         "(conv1 channels 0-3 and part of the head, deepavo_train/warmstart.py), with the "
                         "ridge lambda chosen on the validation split; the warm start is epoch 0 of the "
                         "early stopping, and --epochs 0 exports it as it is. Fine-tune it with --freeze-bn "
                         "and --dropout 0 (both otherwise feed noise into its read-out)")
    ap.add_argument("--freeze-bn", action="store_true",
                    help="batch norm keeps its running statistics while training (fine-tuning: the warm "
                         "start's read-out was fitted for them); with --ema they are not re-estimated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dtype", default="f16", choices=["f16", "f32"])
    ap.add_argument("--max-train-samples", type=int, default=None)
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="time budget: stop after the epoch that passes it and export the best epoch")
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if not 0.0 <= args.ema < 1.0:
        raise SystemExit(f"error: --ema must be in [0, 1), got {args.ema}")
    if args.warm_start != "none" and args.init:
        raise SystemExit("error: --warm-start and --init both set the starting weights; give one")
    if args.batch < 1:
        raise SystemExit(f"error: --batch must be >= 1, got {args.batch}")
    try:
        hidden = tuple(int(h) for h in args.hidden.split(",") if h)
    except ValueError:
        raise SystemExit(f"error: --hidden must be comma-separated layer widths, got {args.hidden!r}")
    if args.warm_start == "linear":
        warmstart.require_head(hidden)
    if args.freeze_bn and args.warm_start == "none" and not args.init:
        print("warning: --freeze-bn without --warm-start or --init keeps the initial batch-norm statistics (0, 1)",
              file=sys.stderr)
    k = args.window
    if k < 1 or args.batch % k != 0:
        raise SystemExit(f"error: --window must be >= 1 and divide --batch ({args.batch}), got {k}")
    t0 = time.time()
    try:
        x_tr, y_tr, meta, train_names, len_tr = data.load_sequences(args.data, args.train.split(","))
        x_va, y_va, meta_va, val_names, len_va = data.load_sequences(args.data, args.val.split(","))
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}")
    same = ("input_height", "input_width", "flow", "camera")
    if any(meta_va.get(k) != meta.get(k) for k in same):
        raise SystemExit("error: validation sequences were exported with another size, flow or camera than the "
                         "training ones")
    if args.max_train_samples:
        x_tr, y_tr = x_tr[: args.max_train_samples], y_tr[: args.max_train_samples]
        ends = np.minimum(np.cumsum(len_tr), len(x_tr))
        len_tr = list(np.diff(ends, prepend=0))
    train_starts = data.window_starts(len_tr, k)
    val_windows = data.window_starts(len_va, k, step=k)
    if len(train_starts) == 0 or len(val_windows) == 0:
        raise SystemExit(f"error: --window {k}: no {'training' if len(train_starts) == 0 else 'validation'} "
                         f"sequence has {k} consecutive pairs"
                         + (" (after --max-train-samples)" if args.max_train_samples and len(train_starts) == 0 else ""))
    # Validation on whole windows only (all of it when k = 1).
    val_idx = (val_windows[:, None] + np.arange(k)).reshape(-1)
    x_va, y_va = x_va[val_idx], y_va[val_idx]
    height, width = meta["input_height"], meta["input_width"]
    geo = model.geometry(height, width)
    # Normalisation (folded into the exported file): pooled flow / input_scale, targets standardised.
    input_scale = float(np.sqrt(np.mean(x_tr.astype(np.float64) ** 2)) + 1e-6)
    t_mean = y_tr.mean(axis=0) * np.array([1.0, 0.0])  # yaw is zero-mean by symmetry
    # Floors keep a turn-free training set from blowing up the yaw scale.
    t_std = np.maximum(y_tr.std(axis=0), [0.05, 0.005])
    print(f"train {len(x_tr)} pairs ({','.join(train_names)}), val {len(x_va)} ({','.join(val_names)}), "
          f"input {width}x{height}, attention {args.attention}; input scale {input_scale:.3f} px, "
          f"dp mean {t_mean[0]:.3f} std {t_std[0]:.3f} m, dphi std {t_std[1]:.4f} rad", flush=True)

    key = jax.random.PRNGKey(args.seed)
    key, init_key = jax.random.split(key)
    params, state = model.init_params(init_key, height, width, args.attention, hidden)
    if args.init:
        params, state = export.unfold_normalisation(args.init, params, state, input_scale, t_mean, t_std)
        print(f"initialised from {args.init}", flush=True)
    if args.warm_start == "linear":
        params, state = warmstart.fit(params, state, x_tr, (y_tr - t_mean) / t_std, x_va, (y_va - t_mean) / t_std,
                                      height, width, args.attention, input_scale,
                                      log=lambda m: print(m, flush=True))
    steps_per_epoch = max(1, len(x_tr) // args.batch)
    schedule = optax.exponential_decay(args.lr, transition_steps=args.lr_halving * steps_per_epoch,
                                       decay_rate=0.5, staircase=True)
    opt = optax.adam(schedule, b1=0.9, b2=0.99)
    opt_state = opt.init(params)
    mean_j, std_j = jnp.asarray(t_mean, jnp.float32), jnp.asarray(t_std, jnp.float32)

    def loss_fn(params, state, xb, yb, train, key):
        pred_n, new_state = model.forward(params, state, xb / input_scale, height, width, args.attention,
                                          train=train, dropout=args.dropout, key=key,
                                          batch_stats=train and not args.freeze_bn)
        pred = pred_n * std_j + mean_j
        # Rows come in windows of k consecutive pairs; k = 1 is the per-pair loss.
        err = k * jnp.mean((pred - yb).reshape(-1, k, 2), axis=1) ** 2
        return jnp.mean(err[:, 0] + args.alpha * err[:, 1]), new_state

    @jax.jit
    def train_step(params, state, opt_state, xb, yb, key):
        (loss, new_state), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, state, xb, yb, True, key)
        updates, opt_state = opt.update(grads, opt_state, params)
        state = {**state, **new_state}
        return optax.apply_updates(params, updates), state, opt_state, loss

    @jax.jit
    def eval_loss(params, state, xb, yb):
        return loss_fn(params, state, xb, yb, False, None)[0]

    def evaluate(params, state, x, y):
        """Mean loss over x, y made of whole windows of k pairs."""
        total, n, chunk = 0.0, 0, max(1, 256 // k) * k
        for i in range(0, len(x), chunk):
            xb, yb = jnp.asarray(x[i:i + chunk]), jnp.asarray(y[i:i + chunk], jnp.float32)
            total += float(eval_loss(params, state, xb, yb)) * len(xb)
            n += len(xb)
        return total / n

    @jax.jit
    def ema_update(avg, params):
        return jax.tree_util.tree_map(lambda a, p: args.ema * a + (1.0 - args.ema) * p, avg, params)

    @jax.jit
    def bn_refresh(params, state, xb):
        _, new_state = model.forward(params, state, xb / input_scale, height, width, args.attention, train=True)
        return {**state, **new_state}

    def averaged_state(params, state):
        """Batch-norm running statistics re-estimated for the averaged weights: 24 batches of 256
        clean training pairs, momentum 0.1 from the current statistics (0.9^24 = 8 % of them
        remain). Draws from the training generator, so --ema also changes the shuffling.
        With --freeze-bn the statistics stay as they are."""
        if args.freeze_bn:
            return state
        for _ in range(24):
            state = bn_refresh(params, state, jnp.asarray(x_tr[rng.integers(0, len(x_tr), 256)]))
        return state

    rng = np.random.default_rng(args.seed)
    averaged = params
    best = (np.inf, params, state, 0)
    if args.warm_start != "none" or args.init:
        # The starting weights compete in the early stopping: a fine-tune that only hurts keeps them.
        best = (evaluate(params, state, x_va, y_va), params, state, 0)
        print(f"epoch   0  ({'warm start' if args.warm_start != 'none' else 'initial file'})  val {best[0]:.5f}",
              flush=True)
    history = []
    windows_per_batch = args.batch // k
    for epoch in range(1, args.epochs + 1):
        e0 = time.time()
        # An epoch is as many pairs as the training set has, in random windows (pairs when k = 1).
        order = train_starts[rng.permutation(len(train_starts))]
        order = np.resize(order, steps_per_epoch * windows_per_batch)
        losses = []
        for s in range(steps_per_epoch):
            idx = (order[s * windows_per_batch:(s + 1) * windows_per_batch, None] + np.arange(k)).reshape(-1)
            xb, yb = x_tr[idx], y_tr[idx]
            if args.mirror:
                flip = np.repeat(rng.random(windows_per_batch) < 0.5, k)
                if flip.any():
                    xm, ym = data.mirror(xb[flip], yb[flip], geo)
                    xb, yb = xb.copy(), yb.copy()
                    xb[flip], yb[flip] = xm, ym
            if args.noise > 0:
                xb = xb + rng.normal(0, args.noise, xb.shape).astype(np.float32)
            key, sub = jax.random.split(key)
            params, state, opt_state, loss = train_step(params, state, opt_state, jnp.asarray(xb),
                                                        jnp.asarray(yb, jnp.float32), sub)
            if args.ema > 0:
                averaged = ema_update(averaged, params)
            losses.append(float(loss))
        train_loss = float(np.mean(losses))
        candidate, cand_state = (averaged, averaged_state(averaged, state)) if args.ema > 0 else (params, state)
        val_loss = evaluate(candidate, cand_state, x_va, y_va)
        history.append((epoch, train_loss, val_loss))
        improved = val_loss < best[0]
        if improved:
            best = (val_loss, candidate, cand_state, epoch)
        dt = time.time() - e0
        print(f"epoch {epoch:3d}  train {train_loss:.5f}  val {val_loss:.5f}{'  *' if improved else ''}  "
              f"lr {float(schedule(epoch * steps_per_epoch)):.2e}  {dt:.1f} s ({steps_per_epoch * args.batch / dt:.0f} samples/s)",
              flush=True)
        if epoch - best[3] >= args.patience:
            print(f"early stop: no validation gain for {args.patience} epochs", flush=True)
            break
        if args.max_minutes is not None and time.time() - t0 > 60 * args.max_minutes:
            print(f"time budget of {args.max_minutes} min reached", flush=True)
            break
    val_loss, params, state, best_epoch = best
    train_idx = (data.window_starts(len_tr, k, step=k)[:, None] + np.arange(k)).reshape(-1)
    final_train = evaluate(params, state, x_tr[train_idx], y_tr[train_idx])
    provenance = {
        "provenance": "training/deepavo_train/train.py (JAX)",
        # The folder's name only: a full path would record this machine's layout.
        "dataset": "deepavo features export '" + os.path.basename(os.path.normpath(args.data)) + "'",
        "train_sequences": ",".join(train_names),
        "val_sequences": ",".join(val_names),
        "flow": meta["flow"],
        "epochs": str(len(history)),
        "best_epoch": str(best_epoch),
        "alpha": repr(args.alpha),
        "window": str(k),
        "batch": str(args.batch),
        "lr": repr(args.lr),
        "lr_halving": str(args.lr_halving),
        "patience": str(args.patience),
        "hidden": args.hidden,
        "seed": str(args.seed),
        "dropout": repr(args.dropout),
        "mirror": str(args.mirror),
        "noise": repr(args.noise),
        "ema": repr(args.ema),
        "init": str(args.init),
        "warm_start": args.warm_start,
        "freeze_bn": str(args.freeze_bn),
        "train_loss": f"{final_train:.6g}",
        "val_loss": f"{val_loss:.6g}",
        "train_seconds": f"{time.time() - t0:.0f}",
        "max_minutes": repr(args.max_minutes),
    }
    if meta.get("camera"):
        # The camera the network learned (`deepavo run` resamples other cameras into it).
        provenance["camera"] = meta["camera"]
    extra = os.path.join(args.data, "synth_seeds.txt")
    if os.path.exists(extra):
        with open(extra) as f:
            provenance["dataset_seeds"] = f.read().strip()
    export.export(args.out, params, state, height, width, args.attention, input_scale, t_mean, t_std,
                  metadata=provenance, dtype=args.dtype)
    print(f"wrote {args.out}: best epoch {best_epoch}, train loss {final_train:.5f}, val loss {val_loss:.5f}, "
          f"{time.time() - t0:.0f} s", flush=True)
    return {"history": history, "val_loss": val_loss, "train_loss": final_train, "params": params, "state": state,
            "input_scale": input_scale, "t_mean": t_mean, "t_std": t_std}


if __name__ == "__main__":
    main()
