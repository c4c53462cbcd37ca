"""Training a PHNN on the paper's one-step loss, or on windows of K steps.

Steps run as compiled blocks (``lax.scan``) with the data resident on the device;
evaluation and progress happen only between blocks. ``train_ensemble`` runs one block
for many seeds in one program, and a device mesh (``phctl._runtime.parallel``) shares out a
model's minibatches or an ensemble's members. Every random choice comes
from ``seed``: the minibatch of step s is drawn with ``fold_in(key, s)``, so the
result does not depend on the block size, and the same data, options and seed
give a bit-identical model.

Beyond the one-step loss, :class:`Windows` hold the trajectories themselves and
every start of a window of ``horizon`` transitions: the loss rolls the model out
from each window's first state under the recorded controls and steps, and
penalises every predicted state (multiple shooting, with the measured states as
the shooting nodes). A :class:`Curriculum` grows the horizon in stages; held-out
``validate`` errors can keep the best model and stop early (``TrainOptions.keep``,
``patience``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import PartitionSpec

from .._runtime.host import to_device
from .._runtime.parallel import AXIS, gathered, padded_count, replicated, split_leading
from .._runtime.stored import stored
from ..errors import InvalidInputError, NumericalError, UsageError
from ..models import PHNN, PHNNConfig, split_units, trainable_filter
from ..systems.base import AbstractPortHamiltonian
from ._linear import linear_start
from ._losses import multi_step_loss, one_step_loss
from ._options import (
    LOG_EVERY,
    Checkpoints,
    FitResult,
    M,
    Monitor,
    Selection,
    TrainOptions,
    TrainState,
    make_optimiser,
)
from ._windows import Curriculum, Windows


def init_model(config: PHNNConfig, seed: int, *, J=None, data: Windows | None = None) -> PHNN:
    """A PHNN of ``config`` initialised from ``seed`` (J for a custom structure), built by one
    compiled program per config and J, whatever the seed: the same bits as building it eagerly,
    without compiling each of its random draws and broadcasts as a program of its own.

    With ``config.quadratic`` and ``data`` (windows of the training data, for example
    ``phctl.workflows.training.linear_start_windows``), the quadratic part of H starts at the data's best linear
    port-Hamiltonian model (:func:`linear_start`: Levenberg-Marquardt on the host, whose
    residuals and Jacobian are one more program)."""
    structure = None if J is None else tuple(map(tuple, np.asarray(J, dtype=float).tolist()))
    # The units go in as arrays, so that one program serves every recording of these shapes.
    static, units = split_units(config)
    # Its arrays from a stored program (no trace or lowering where it is kept), the rest (the
    # config, the activations) from a trace of shapes only: eqx.filter_jit's model, bit for bit.
    shapes = eqx.filter_eval_shape(_build, static, structure, seed_array(seed), units)
    arrays = _init_program(static, structure, seed_array(seed), units)
    model = eqx.combine(arrays, eqx.filter(shapes, _is_shape, inverse=True))
    return linear_start(model, data) if config.quadratic and data is not None else model


def _build(config: PHNNConfig, structure, seed, units=None) -> PHNN:
    """The PHNN of ``config`` (units as the marker) from ``seed``, with ``units`` as its arrays."""
    init_key, _ = jax.random.split(jax.random.PRNGKey(seed))
    return PHNN(config, J=None if structure is None else np.asarray(structure), key=init_key, units=units)


def _is_shape(leaf) -> bool:
    return isinstance(leaf, jax.ShapeDtypeStruct)


def _init_outputs(config: PHNNConfig, structure, seed, units=None):
    """The treedef of what :func:`_init_program` returns, from a trace of shapes only."""
    return jax.tree_util.tree_structure(
        eqx.filter(eqx.filter_eval_shape(_build, config, structure, seed, units), _is_shape)
    )


@stored(outputs=_init_outputs)
def _init_program(config: PHNNConfig, structure, seed, units=None) -> PHNN:
    """The arrays of :func:`_build`'s model (None in place of everything else)."""
    return eqx.filter(_build(config, structure, seed, units), eqx.is_array)


def seed_array(seed: int | list[int]) -> np.ndarray:
    """A seed as a NumPy integer, which compiled programs take as an argument (a Python int
    would be a static one, compiled anew for each seed); PRNGKey gives it the same key."""
    return np.asarray(seed, jax.dtypes.canonicalize_dtype(np.int64))


def _batch_key(seed):
    return jax.random.split(jax.random.PRNGKey(seed))[1]


def _bootstrap_key(seed):
    return jax.random.fold_in(jax.random.PRNGKey(seed), 0x626F6F74)


def _block(  # noqa: PLR0913 - a compiled program: traced arrays, then its static settings
    params,
    static,
    opt_state,
    seed,
    first_step,
    data,
    dt,
    *,
    optimiser_spec,
    steps,
    batch_size,
    mesh=None,
    bootstrap=False,
):
    """``steps`` Adam steps from ``first_step``; the minibatch of step s is drawn with
    ``fold_in(key, s)``, ``key`` the second half of ``PRNGKey(seed)``.

    With ``bootstrap`` the minibatches are drawn from a resample of the data (as many
    transitions or windows, drawn with replacement by a key of the seed's own), the same in
    every block: bagging, so that ensemble members see different data.

    With a ``mesh`` each device takes an equal slice of every minibatch (``shard_map``)
    and the loss and gradients are those of the whole minibatch's mean.
    """
    # The optimiser is rebuilt from hashable settings so that compiled blocks are
    # reused across calls (an optax object would be a new static argument each time).
    optimiser = make_optimiser(*optimiser_spec)
    key = _batch_key(seed)
    windowed = isinstance(data, Windows)
    count = data.count if windowed else data[0].shape[0]
    resample = jax.random.randint(_bootstrap_key(seed), (count,), 0, count) if bootstrap else None

    def loss(model, batch):
        if windowed:
            return multi_step_loss(model, *batch)
        x, u, xn = batch
        return one_step_loss(model, x, u, xn, dt)

    def loss_and_grads(params, batch: tuple[jax.Array, ...], share=1):
        return jax.value_and_grad(lambda p: loss(eqx.combine(p, static), batch) / share)(params)

    if mesh is not None:

        def local(params, batch):
            # Each device's loss is its slice's mean over the device count. The gradient
            # with respect to the replicated params is summed across devices by shard_map
            # itself (the transpose of replicating them), so it is the whole batch's mean.
            loss, grads = loss_and_grads(params, batch, mesh.size)
            return jax.lax.psum(loss, AXIS), grads

        sharded = jax.shard_map(
            local, mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec(AXIS)), out_specs=PartitionSpec()
        )
    else:
        sharded = loss_and_grads

    def step(carry, s):
        params, opt_state = carry
        idx = jax.random.randint(jax.random.fold_in(key, s), (batch_size,), 0, count)
        idx = idx if resample is None else resample[idx]
        batch = data.draw(idx) if windowed else tuple(a[idx] for a in data)
        value, grads = sharded(params, batch)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), value

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), first_step + jnp.arange(steps))
    return params, opt_state, losses


def _block_outputs(params, static, opt_state, *args, **kwargs):
    """The treedef of what :func:`_block` returns: parameters and optimiser state like its own, and the losses."""
    return jax.tree_util.tree_structure((params, opt_state, 0))


_run_block = stored(_block, outputs=_block_outputs)


@eqx.filter_jit
def _run_members(  # noqa: PLR0913 - a compiled program: traced arrays, then its static settings
    params,
    static,
    opt_state,
    seeds,
    first_step,
    data,
    dt,
    *,
    optimiser_spec,
    steps,
    batch_size,
    vectorize,
    mesh,
    bootstrap=False,
):
    """One block for every ensemble member (leading axis of params, opt_state, seeds).

    Without ``vectorize`` the members run one after another inside the program
    (``lax.map``), each computing exactly what ``_run_block`` computes for it; with
    it they run as one ``vmap``, whose batched matrix products round differently.
    With a mesh each device takes an equal share of the members (``shard_map``).
    """
    static_arrays, static_rest = eqx.partition(static, eqx.is_array)

    def local(params, opt_state, seeds, static_arrays, first_step, data, dt):
        def one(p, o, k):
            return _block(
                p,
                eqx.combine(static_arrays, static_rest),
                o,
                k,
                first_step,
                data,
                dt,
                optimiser_spec=optimiser_spec,
                steps=steps,
                batch_size=batch_size,
                bootstrap=bootstrap,
            )

        if vectorize:
            return jax.vmap(one)(params, opt_state, seeds)
        return jax.lax.map(lambda a: one(*a), (params, opt_state, seeds))

    args = (params, opt_state, seeds, static_arrays, first_step, data, dt)
    if mesh is None:
        return local(*args)
    split, same = PartitionSpec(AXIS), PartitionSpec()
    return jax.shard_map(
        local, mesh=mesh, in_specs=(split, split, split, same, same, same, same), out_specs=(split, split, split)
    )(*args)


def _runner(program, static, seeds, stages: Curriculum, options: TrainOptions, *, count: int, mesh, **settings):
    """The driver's ``run`` of :func:`fit` and :func:`fit_ensemble`: ``n`` steps from step ``done``
    by ``program`` (``_run_block`` for one model, ``_run_members`` for an ensemble) on the data of
    that step's stage, and the losses on the host (no program), one row for each of ``count`` members."""

    def run(params, opt_state, done, n):
        data, dt_array = stages.at(done)
        params, opt_state, losses = program(
            params,
            static,
            opt_state,
            seeds,
            np.asarray(done),
            data,
            dt_array,
            optimiser_spec=options.optimiser_spec,
            steps=n,
            batch_size=options.batch_size,
            mesh=mesh,
            bootstrap=options.bootstrap,
            **settings,
        )
        return params, opt_state, np.asarray(gathered(mesh, losses)).reshape(-1, n)[:count]

    return run


def initial_state(model: AbstractPortHamiltonian, options: TrainOptions, trainable=None) -> TrainState:
    # Without ``trainable`` the model is a PHNN (the default filter is a PHNN's).
    params, _ = eqx.partition(model, trainable_filter(cast(PHNN, model)) if trainable is None else trainable)
    return TrainState(params, _optimiser_init(params, options.optimiser_spec, False), 0, [], [])


def _optimiser_init(params, spec: tuple, stacked: bool):
    """The optimiser's state for ``params`` (a leading member axis if ``stacked``), without a
    program: Adam's state before step 0 is zeros (its step count and both moments), so it is its
    shapes (traced, not compiled) filled with zeros on the host. ``tests/test_cold_start.py``
    checks it against optax's own ``init``."""
    init = make_optimiser(*spec).init
    shapes = jax.eval_shape(jax.vmap(init) if stacked else init, params)
    return jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), shapes)


def fit(
    model: M,
    transitions,
    dt: float,
    options: TrainOptions,
    *,
    monitor: Monitor = Monitor(),
    checkpoints: Checkpoints = Checkpoints(),
    trainable=None,
    mesh=None,
) -> FitResult[M]:
    """Adam on the one-step loss over ``transitions`` = (x, u, x_next) arrays.

    ``transitions`` may instead be :class:`Windows` (the multi-step loss; ``dt`` is then
    unused, each window carrying its steps) or a :class:`Curriculum` of them.
    ``monitor`` (:class:`Monitor`) evaluates, validates and reports between blocks; with
    validation the result's ``selection`` says which model it is. ``checkpoints``
    (:class:`Checkpoints`) saves the state and resumes from one. Blocks, checkpoints and
    logging never change what is computed: the batch of step s depends on s alone.
    ``trainable`` is a filter spec of the leaves to optimise (default: a PHNN's all
    but J); the rest stay frozen, e.g. the submodels when fitting a coupling.
    ``mesh`` (see ``phctl._runtime.parallel.device_mesh``) splits each minibatch across its
    devices: the same model up to float32 rounding of the batch mean.
    """
    options.check_validation(monitor.validate is not None)
    stages = _device_data(transitions, dt, mesh)
    # Without ``trainable`` the model is a PHNN (the default filter is a PHNN's).
    spec_tree = trainable_filter(cast(PHNN, model)) if trainable is None else trainable
    _, static = eqx.partition(model, spec_tree)
    state = checkpoints.resume if checkpoints.resume is not None else initial_state(model, options, spec_tree)
    params, opt_state = state.params, state.opt_state
    seed = seed_array(options.seed)
    if mesh is not None:
        if options.batch_size % mesh.size:
            raise UsageError(
                f"batch_size {options.batch_size} does not split evenly over {mesh.size} devices", param="batch_size"
            )
        params, opt_state, static = replicated(mesh, (params, opt_state, static))

    run = _runner(_run_block, static, seed, stages, options, count=1, mesh=mesh)

    def checkpoint(at: TrainState):
        assert checkpoints.save is not None  # _loop checkpoints only when it is given
        single = dataclasses.replace(at, history=list(at.history[0]), pending_losses=list(at.pending_losses[0]))
        checkpoints.save(single)

    driver = _Driver(
        run=run,
        members=lambda p: [eqx.combine(p, static)],
        choose=lambda best, params, better: params if better[0] else best,
        checkpoint=checkpoint,
    )
    start = dataclasses.replace(
        state,
        params=params,
        opt_state=opt_state,
        history=[list(state.history)],
        pending_losses=[list(state.pending_losses)],
    )
    end = _loop(driver, start, options, monitor, checkpoints.every if checkpoints.save else 0, stages.boundaries())
    params, best, selection, histories = end.params, end.best, end.selection, end.history
    kept = best if options.keep == "best" and best is not None else params
    model = cast(M, eqx.combine(kept, static))
    check_finite(model)
    return FitResult(model=model, history=histories[0], selection=_selection_record(options, selection, 0))


def initial_ensemble_state(models: list[PHNN], options: TrainOptions) -> TrainState:
    """An ensemble's state before step 0: every leaf stacked along a leading member axis,
    one history (and pending-loss list) per member."""
    params = _stack([eqx.partition(m, trainable_filter(m))[0] for m in models])
    opt_state = _optimiser_init(params, options.optimiser_spec, True)
    return TrainState(params, opt_state, 0, [[] for _ in models], [[] for _ in models])


def fit_ensemble(  # noqa: PLR0913 - fit's arguments, with the seeds that pair with the models
    models: list[PHNN],
    transitions,
    dt: float,
    options: TrainOptions,
    seeds: list[int],
    *,
    monitor: Monitor = Monitor(),
    checkpoints: Checkpoints = Checkpoints(),
    mesh=None,
    vectorize: bool = False,
) -> list[FitResult[PHNN]]:
    """Train ``models[i]`` with minibatches of ``seeds[i]``, all in one compiled program.

    The models share their architecture and J (e.g. ``init_model(config, seed)`` for
    each seed). Without ``vectorize`` every member is bit-identical to what
    ``train(models[i], ..., replace(options, seed=seeds[i]))`` returns; with it the
    members run as one ``vmap`` (faster on a CPU, equal up to float32 rounding). A
    ``mesh`` gives each device an equal share of the members (padding the last share
    with copies of member 0, whose results are dropped). ``monitor`` and ``checkpoints``
    work as in :func:`fit`, with the state of :func:`initial_ensemble_state`; a
    checkpoint holds no padding, so it resumes on any number of devices. With
    validation each member keeps its own best model; ``patience`` stops the run once
    every member has run out of it.
    """
    if len(models) != len(seeds) or not models:
        raise UsageError("an ensemble needs one seed per model, and at least one model")
    options.check_validation(monitor.validate is not None)
    stages = _device_data(transitions, dt, None)
    _, static = eqx.partition(models[0], trainable_filter(models[0]))
    count = len(models)
    state = checkpoints.resume if checkpoints.resume is not None else initial_ensemble_state(models, options)
    pad = padded_count(count, mesh) - count

    def padded(tree):  # copies of member 0 fill the last device's share, on the host (no program)
        return jax.tree_util.tree_map(_pad_on_host(pad), tree) if pad else tree

    def unpadded(tree):
        return _first_members(gathered(mesh, tree), count) if pad else gathered(mesh, tree)

    params, opt_state = padded((state.params, state.opt_state))
    best = None if state.best is None else padded(state.best)
    member_seeds = seed_array(list(seeds) + [seeds[0]] * pad)
    if mesh is not None:  # from the host: a device_put of device arrays would compile a slice per leaf
        params, opt_state = jax.tree_util.tree_map(np.asarray, (params, opt_state))
        params, opt_state, member_seeds = jax.device_put((params, opt_state, member_seeds), split_leading(mesh))
        stages = Curriculum(tuple((first, replicated(mesh, data)) for first, data in stages.stages))
        static = replicated(mesh, static)

    run = _runner(_run_members, static, member_seeds, stages, options, count=count, mesh=mesh, vectorize=vectorize)

    def unstack(params):
        return [eqx.combine(p, static) for p in _member_list(gathered(mesh, params), count)]

    def checkpoint(at: TrainState):
        assert checkpoints.save is not None  # _loop checkpoints only when it is given
        checkpoints.save(
            TrainState(
                unpadded(at.params),
                unpadded(at.opt_state),
                at.step,
                [list(h) for h in at.history],
                [list(p) for p in at.pending_losses],
                None if at.best is None else unpadded(at.best),
                at.selection,
            )
        )

    def choose(best, params, better):
        mask = np.concatenate([better, np.zeros(pad, bool)])
        return jax.tree_util.tree_map(
            lambda b, p: jnp.where(jnp.asarray(mask).reshape((-1,) + (1,) * (p.ndim - 1)), p, b), best, params
        )

    driver = _Driver(run=run, members=unstack, choose=choose, checkpoint=checkpoint)
    start = TrainState(
        params,
        opt_state,
        state.step,
        [list(h) for h in state.history],
        [list(p) for p in state.pending_losses],
        best,
        state.selection,
    )
    end = _loop(driver, start, options, monitor, checkpoints.every if checkpoints.save else 0, stages.boundaries())
    params, best, selection, histories = end.params, end.best, end.selection, end.history
    trained = unstack(best if options.keep == "best" and best is not None else params)
    for model in trained:
        check_finite(model)
    return [
        FitResult(model=m, history=h, selection=_selection_record(options, selection, i))
        for i, (m, h) in enumerate(zip(trained, histories))
    ]


def _pad_on_host(pad: int):
    def pad_leaf(leaf):
        a = np.asarray(leaf)
        return np.concatenate([a, np.repeat(a[:1], pad, axis=0)])

    return pad_leaf


@eqx.filter_jit
def _first_members(tree, count: int):
    """The first ``count`` members of a stacked ``tree``, stacked (one program for every leaf)."""
    return jax.tree_util.tree_map(lambda a: a[:count], tree)


@eqx.filter_jit
def _member_list(tree, count: int) -> list:
    """The first ``count`` members of a stacked ``tree``, one tree each (one program for every slice)."""
    return [jax.tree_util.tree_map(lambda a, i=i: a[i], tree) for i in range(count)]


@eqx.filter_jit
def _stack(trees):
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *trees)


def _selection_record(options: TrainOptions, selection: list[Selection] | None, member: int) -> dict | None:
    """What the stored model records of its validation: which model it is, and why."""
    if selection is None:
        return None
    return {"keep": options.keep, **selection[member].to_json()}


def _device_data(transitions, dt, mesh) -> Curriculum:
    """The training data on the device, as stages of (data, dt) (one stage without a curriculum)."""
    curriculum = transitions if isinstance(transitions, Curriculum) else Curriculum(((0, transitions),))
    stages = []
    for first, data in curriculum.stages:
        if isinstance(data, Windows):
            if data.count == 0:
                raise InvalidInputError("training data hold no windows")
            data_dt = (data, np.asarray(0.0, data.states.dtype))  # each window carries its own steps
        else:
            x, u, xn = to_device(tuple(data))
            if x.shape[0] == 0:
                raise InvalidInputError("training data hold no transitions")
            data_dt = ((x, u, xn), np.asarray(dt, x.dtype))
        if mesh is not None:
            data_dt = replicated(mesh, data_dt)
        stages.append((first, data_dt))
    return Curriculum(tuple(stages))


@dataclasses.dataclass(frozen=True)
class _Driver:
    """How :func:`_loop` drives one model or an ensemble.

    ``run(params, opt_state, done, n)`` advances every member n steps and returns their
    losses as a (members, n) array; ``members(params)`` gives the models;
    ``choose(best, params, better)`` (better: one bool per member) updates the params of
    each member's lowest validation error; ``checkpoint(state)`` saves the loop's state.
    """

    run: Callable
    members: Callable
    choose: Callable
    checkpoint: Callable


def _loop(
    driver: _Driver, state: TrainState, options: TrainOptions, monitor: Monitor, checkpoint_every: int, boundaries
) -> TrainState:
    """Compiled blocks until ``options.steps``, logging, evaluating and checkpointing between them.

    ``state`` holds one history and one list of pending losses per member (a single model:
    lists of one). Blocks also end at ``boundaries`` (a curriculum's stages). With
    validation, ``state.best`` holds the params of each member's lowest validation error
    so far and ``state.selection`` each member's {best_step, best_error, since,
    final_error, stopped_at}. Returns the state at the end.
    """
    params, opt_state, done, best, selection = state.params, state.opt_state, state.step, state.best, state.selection
    histories, pendings = state.history, state.pending_losses
    evaluate, eval_every, validate = monitor.evaluate, monitor.eval_every, monitor.validate
    block_size, on_block = monitor.block_size, monitor.on_block
    val_every = (eval_every if eval_every > 0 else LOG_EVERY) if validate is not None else 0
    if validate is not None and selection is None:
        # The start is a candidate too: a model started at a linear fit can be the best there is.
        start = [float(validate(m)) for m in driver.members(params)]
        selection = [Selection.start(e) for e in start]
        best = params
    # Blocks end at every log, evaluation, validation and checkpoint, at a stage, and at the end.
    ends = (block_size, LOG_EVERY, *(every for every in (eval_every, checkpoint_every, val_every) if every > 0))
    while done < options.steps:
        n = min([options.steps, *((done // every + 1) * every for every in ends), *(b for b in boundaries if b > done)])
        params, opt_state, losses = driver.run(params, opt_state, done, n - done)
        done = n
        losses = _finite_losses(losses, done)
        final = done == options.steps
        evaluated = evaluate is not None and ((eval_every > 0 and done % eval_every == 0) or final)
        validated = validate is not None and (done % val_every == 0 or final)
        models = driver.members(params) if evaluated or validated else []
        # evaluated implies evaluate is not None; errors is not None exactly when evaluated.
        errors = [float(evaluate(m)) for m in models] if evaluated and evaluate is not None else None
        val_errors = [float(validate(m)) for m in models] if validated and validate is not None else None
        _log(
            histories,
            pendings,
            losses,
            done,
            done % LOG_EVERY == 0 or final or evaluated or validated,
            {"test_error": errors, "val_error": val_errors},
        )
        progress = {"step": done, "train_loss": float(losses.mean())}
        if errors is not None:
            progress["test_error"] = float(np.mean(errors))
        stop = False
        if val_errors is not None:
            assert selection is not None  # set whenever validate is given
            progress["val_error"] = float(np.mean(val_errors))
            selection, better, stop = _select(selection, val_errors, done, options.patience)
            best = params if best is None else driver.choose(best, params, better)
        if on_block is not None:
            on_block(progress)
        if stop:
            break
        if checkpoint_every > 0 and done % checkpoint_every == 0 and not final:
            driver.checkpoint(TrainState(params, opt_state, done, histories, pendings, best, selection))
    return TrainState(params, opt_state, done, histories, pendings, best, selection)


def _finite_losses(losses, done: int) -> np.ndarray:
    """The block's losses (members, n) in float64, or a NumericalError if one is not finite."""
    losses = np.asarray(losses, np.float64)
    if not np.all(np.isfinite(losses)):
        member, bad = np.argwhere(~np.isfinite(losses))[0]
        which = f" of member {member + 1}" if losses.shape[0] > 1 else ""
        raise NumericalError(
            f"training diverged: the loss{which} became {losses[member, bad]} by step {done}; "
            "lower learning_rate, or train in float64 (x64) where the data's magnitudes or the model's "
            "grow past what float32 holds",
            param=("learning_rate", "x64"),
        )
    return losses


def _log(histories, pendings, losses, done: int, logged: bool, errors: dict[str, list[float] | None]) -> None:
    """Each member's losses into its pending list and, when ``logged``, a history entry of
    their mean and of each error given (test_error, val_error)."""
    for i, (history, pending) in enumerate(zip(histories, pendings)):
        pending.extend(losses[i].tolist())
        if logged:
            entry = {"step": done, "train_loss": float(np.mean(pending))}
            pending.clear()
            entry.update({key: values[i] for key, values in errors.items() if values is not None})
            history.append(entry)


def _select(
    selection: list[Selection], val_errors: list[float], done: int, patience: int
) -> tuple[list[Selection], np.ndarray, bool]:
    """Each member's selection record after its validation error; returns (the records, which
    members improved, whether every member has run out of patience, which stops the run)."""
    better = np.array([e < sel.best_error for e, sel in zip(val_errors, selection)])
    selection = [sel.validated(error, done) for sel, error in zip(selection, val_errors)]
    stop = patience > 0 and all(sel.since >= patience for sel in selection)
    if stop:
        selection = [dataclasses.replace(sel, stopped_at=done) for sel in selection]
    return selection, better, stop


def check_finite(model) -> None:
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    # On the host: a jnp.isfinite per leaf shape would compile a kernel each.
    if not all(np.isfinite(np.asarray(leaf)).all() for leaf in leaves):
        raise NumericalError(
            "training diverged: the model's parameters are not finite; lower learning_rate", param="learning_rate"
        )
