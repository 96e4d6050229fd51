"""The eval / bench flags that mirror a node's parameters, generated from its schema.

    add_param_flags(parser, "detection_node", exclude=("ego_mask_frames",), rename={"light_classifier": "lights"})
    p = defaults_with_flags("detection_node", args)   # config/detection_node.yaml, the flags given replacing it

A flag --NAME (NAME the parameter's, "_" -> "-", or `rename`'s) stores into args.<parameter> and defaults
to None, so the node's YAML value decides unless the flag is given; a bool parameter gets --NAME / --no-NAME.
"""
from __future__ import annotations

import argparse
import typing
from typing import Any, Callable, Collection, Mapping

from perception_nodes.params import check_value, load_defaults, node_params
from perception_nodes.params.schema import Param, format_value


def add_param_flags(parser: argparse.ArgumentParser, node: str, names: Collection[str] | None = None, *,
                    exclude: Collection[str] = (), rename: Mapping[str, str] | None = None,
                    notes: Mapping[str, str] | None = None) -> None:
    """A flag per parameter of `node` (those in `names`, else all but `exclude`), in the schema's order;
    `rename`: flag names other than the parameter's; `notes`: what a flag means here, added to its help."""
    params = node_params(node)
    unknown = set(names or ()).union(exclude, rename or (), notes or ()) - {p.name for p in params}
    if unknown:
        raise ValueError(f"{node} has no parameter(s) {', '.join(sorted(unknown))}")
    defaults = load_defaults(node)
    for param in params:
        if (names is None or param.name in names) and param.name not in exclude:
            flag = (rename or {}).get(param.name, param.name).replace("_", "-")
            note = (notes or {}).get(param.name, "")
            text = f"{param.description} (config/{node}.yaml: {format_value(defaults[param.name])}"
            text += f"; {note})" if note else ")"
            parser.add_argument(f"--{flag}", dest=param.name, default=None, help=text.replace("%", "%%"),
                                **_parsing(param))


def defaults_with_flags(node: str, args: argparse.Namespace) -> dict[str, Any]:
    """The node's config/ defaults, each replaced by the value of args' attribute of the same name where that
    is not None (a flag left out keeps the YAML value); a value given is checked against the schema."""
    params = load_defaults(node)
    schema = {p.name: p for p in node_params(node)}
    for key in params:
        value = getattr(args, key, None)
        if value is not None:
            check_value(schema[key], value)
            params[key] = value
    return params


def _parsing(param: Param) -> dict[str, Any]:
    """add_argument's type / action / choices for the parameter's type."""
    if param.type is bool:
        return {"action": argparse.BooleanOptionalAction}
    if typing.get_origin(param.type) is list:
        (item,) = typing.get_args(param.type)
        return {"type": _comma_list(item), "metavar": "V1,V2,..."}
    return {"type": param.type, "choices": param.choices or None}


def _comma_list(item: type) -> Callable[[str], list[Any]]:
    def parse(text: str) -> list[Any]:
        try:
            return [item(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}': expected comma-separated {item.__name__} values") from None

    return parse
