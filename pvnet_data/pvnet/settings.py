"""The settings of a new training run (:func:`run_settings`): a spec file's
train: section with its ``--set`` overrides, or train settings with their
overrides, and the options given one by one; every problem a
:class:`PvnetDataError` in the spec's words (:func:`pvnet_data.errors.validation_message`)
naming where the value came from: the option (``--epochs: ...``), the override
(``--set train.epochs=0: ...``) or the spec file and field. Needs no torch."""

from __future__ import annotations

import shlex
from pathlib import Path

from pydantic import ValidationError

from pvnet_data.errors import PvnetDataError, SpecError, validation_field, validation_message
from pvnet_data.spec.overrides import apply_overrides, override_of
from pvnet_data.spec import DatasetSpec, TrainSpec, load_spec

__all__ = ["OPTIONS", "run_settings", "validate_train_spec", "option_error", "spec_parts"]

#: The command-line options of the train settings given one by one (the
#: ``options`` of :func:`run_settings` and :func:`pvnet_data.pvnet.train.resume`):
#: errors in them name the option.
OPTIONS = {"epochs": "--epochs", "batch_size": "--batch-size", "steps_per_epoch": "--steps-per-epoch",
           "input_size": "--input-size", "workers": "--workers", "backbone_weights": "--backbone-weights"}


def validate_train_spec(data: dict, blame) -> TrainSpec:
    """``data`` as a :class:`TrainSpec`; the first problem becomes ``blame(field,
    message)`` (the spec's wording: :func:`pvnet_data.errors.validation_message`),
    the error naming where the value came from."""
    try:
        return TrainSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise blame(validation_field(err["loc"]), _train_words(validation_message(err))) from None


def _train_words(message: str) -> str:
    """A message about a train setting, sending the reader to the page that
    lists them (docs/training.md), not to the spec's (docs/spec.md)."""
    return message.replace("docs/spec.md lists the fields", "docs/training.md lists the train settings")


def option_error(field: str, message: str, options: dict) -> PvnetDataError | None:
    """The error naming the option (``--epochs: ...``) when ``field`` is one of ``options``."""
    top = field.split(".")[0].split("[")[0]
    return PvnetDataError(f"{OPTIONS.get(top, top)}: {message}") if top in options else None


#: Spec fields outside train: (only a spec file has them).
_SPEC_ONLY = sorted(({"schema"} | set(DatasetSpec.model_fields)) - set(TrainSpec.model_fields)
                    - {"train", "source", "schema_version"})


def _load_spec_file(spec_file, overrides) -> DatasetSpec:
    """:func:`load_spec` with ``overrides``; a problem in an override names it
    (``--set train.epochs=0: ...``), one in the file names the file and field."""
    try:
        return load_spec(spec_file, list(overrides))
    except SpecError as exc:
        if exc.field.startswith("--set "):  # load_spec named the override already
            item = exc.field[len("--set "):]
        else:
            item = override_of(exc.field, overrides)
            if item is None:
                if exc.field.split(".")[0].split("[")[0] == "train":
                    raise SpecError(exc.file, exc.field, _train_words(exc.message)) from None
                raise
        key = item.partition("=")[0].strip()
        message = _train_words(exc.message) if key.startswith("train.") else exc.message
        if message.startswith("unknown key") and key.split(".")[0] in TrainSpec.model_fields:
            message += f"; with a spec file, train settings are in its train: section (--set train.{item})"
        raise PvnetDataError(f"--set {item}: {message}") from None


def spec_parts(ds_spec: DatasetSpec) -> list[str]:
    """The parts ``pvnet-data render`` makes for a spec, in its order (the
    plans of :func:`pvnet_data.generation.render_job.spec_plans`, without
    loading what they need): ``renders`` unless ``renders.count`` is 0,
    ``composites`` and ``scenes`` when the spec has those sections with a
    count."""
    made = [("renders", ds_spec.renders.count > 0 and bool(ds_spec.objects)),
            ("composites", ds_spec.composites is not None and ds_spec.composites.count > 0),
            ("scenes", ds_spec.scenes is not None and ds_spec.scenes.count > 0)]
    return [name for name, yes in made if yes]


def _spec_data(spec_file, overrides) -> tuple[dict, list[Path], list[Path]]:
    """A dataset spec's train: section and its data sets: names without a slash
    are parts of the spec's output.dir (``composites`` left out when the spec
    makes none), other paths, and ``backbone_weights``, are relative to the
    spec file. Without ``train.data`` in the spec (or a ``--set`` of it), the
    data are the parts the spec makes (:func:`spec_parts`)."""
    ds_spec = _load_spec_file(spec_file, overrides)
    root = Path(ds_spec.output.dir)

    def part(name):
        return "/" not in name and not name.startswith(".")

    def where(name):
        return root / name if part(name) else ds_spec.resolve(Path(name))

    if "data" in ds_spec.train.model_fields_set:
        names = [n for n in ds_spec.train.data if not (n == "composites" and ds_spec.composites is None)]
    else:
        names = spec_parts(ds_spec)
        if not names:
            raise PvnetDataError(f"{spec_file}: train.data: the spec makes nothing to train on (renders.count is 0 "
                                 "and it has no composites: or scenes: section); give train.data")
    for field, given in (("train.data", names), ("train.val", ds_spec.train.val)):
        for name in given:
            if not where(name).exists():
                sets = "".join(f" --set {shlex.quote(o)}" for o in overrides
                               if o.partition("=")[0].strip().split(".")[0] != "train")
                how = (f"make it first with `pvnet-data render {shlex.quote(str(spec_file))}{sets}`" if part(name)
                       else "expected a pvnet-data data set folder or part (relative to the spec file)")
                raise PvnetDataError(f"{spec_file}: {field}: {where(name)} does not exist; {how}")
    train = ds_spec.train.model_dump(mode="json")
    if ds_spec.train.backbone_weights is not None:
        train["backbone_weights"] = str(ds_spec.resolve(ds_spec.train.backbone_weights))
    return train, [where(n) for n in names], [where(n) for n in ds_spec.train.val]


def _train_overrides(base: dict, overrides) -> tuple[dict, dict[str, str]]:
    """Without a spec file, ``--set`` sets train settings: ``train.lr=0.01`` or
    ``lr=0.01``; a problem names the override.

    Returns:
        ``(settings, items)``: ``base`` with the overrides applied, and each
        override as ``train.KEY=VALUE`` -> as it was given.
    """
    items, keys = [], {}
    for item in overrides:
        key, eq, value = item.partition("=")
        name = key.strip()
        if name == "train":
            raise PvnetDataError(f"--set {item}: without a spec file, set the train settings one by one "
                                 "(e.g. --set train.epochs=10)")
        full = name if name.startswith("train.") else f"train.{name}"
        top = full.split(".")[1]
        if top in _SPEC_ONLY:
            raise PvnetDataError(f"--set {item}: {top} is a field of a spec file; without one, only train "
                                 "settings can be set (e.g. --set train.epochs=10)")
        keys[f"{full}{eq}{value}"] = item
        items.append(f"{full}{eq}{value}")
    try:
        wrapped = apply_overrides({"train": base}, items)
    except SpecError as exc:
        # apply_overrides names the override itself (``--set train.epochs=[1``) or the field it set
        item = exc.field[len("--set "):] if exc.field.startswith("--set ") else override_of(exc.field, items)
        raise PvnetDataError(f"--set {keys.get(item, item or exc.field)}: {exc.message}") from None
    return wrapped["train"], keys


def run_settings(spec_file=None, overrides=(), data=None, val=None,
                 options: dict | None = None) -> tuple[TrainSpec, list[Path], list[Path]]:
    """The settings and data sets of a new run.

    Args:
        spec_file: a dataset spec file whose train: section and output to use;
            ``data`` and ``val`` are not used with one.
        overrides: ``key=value`` overrides: of the spec file's fields (e.g.
            ``train.epochs=10``) with one, else of train settings (``lr=0.01``).
        options: train settings given one by one (None values are not given);
            they override both the spec file and ``overrides`` (``--epochs 1``
            wins over ``--set train.epochs=10``).
        data, val: data sets (or parts) to train and validate on, without a spec file.

    Returns:
        ``(train_spec, data_paths, val_paths)``.

    Raises:
        PvnetDataError: naming the option (``--epochs: ...``), the override
            (``--set train.epochs: ...``) or the spec file and field a problem
            is in.
    """
    options = {k: v for k, v in (options or {}).items() if v is not None}
    overrides = list(overrides or ())
    for item in overrides:
        if "=" not in item or not item.partition("=")[0].strip():
            raise PvnetDataError(f"--set {item}: expected KEY=VALUE, such as --set train.epochs=10")
    if spec_file:
        for name, given in (("--data", data), ("--val", val)):
            if given:
                raise PvnetDataError(f"{name}: not used with a spec file: {spec_file}'s train.data and train.val "
                                     "say what to train and validate on (change them with --set train.data=[...], "
                                     "or give --data without a spec file)")
        base, data_paths, val_paths = _spec_data(spec_file, overrides)
        base.update(options)

        def blame(field, message):  # the spec's own values were valid: an option's is not
            return option_error(field, message, options) or SpecError(spec_file, f"train.{field}", message)
    else:
        data_paths, val_paths = [Path(p) for p in (data or [])], [Path(p) for p in (val or [])]
        if not data_paths:
            raise PvnetDataError("give a spec file or --data DATASET... (the data sets to train on)")
        base, keys = _train_overrides({}, overrides)
        base.update(options)  # as with a spec file: an option overrides a --set of the same setting

        def blame(field, message):
            error = option_error(field, message, options)
            if error is not None:
                return error
            item = override_of(f"train.{field}", list(keys))
            if item is not None:
                return PvnetDataError(f"--set {keys[item]}: {message}")
            return PvnetDataError(f"train.{field}: {message}")
    return validate_train_spec(base, blame), data_paths, val_paths
