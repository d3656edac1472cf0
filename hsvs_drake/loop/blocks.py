"""The paper's blocks by name, and how a user's own block takes a stock block's place.

Every replaceable block of the loop is built through `make_block(name, scenario, stock,
blocks)`: `stock` is the block this package builds for the scenario; `blocks` maps a
block name to a factory called as `factory(scenario, stock)` that returns the System to
use instead (it may wrap the stock block or ignore it). The replacement must have every
named port the stock block has, so the loop wires it as it wires the stock one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from pydrake.systems.framework import System

from hsvs_drake.config import ConfigError

BLOCK_NAMES = (
    "camera",
    "vision_estimator",
    "smoothing_filter",
    "ekf",
    "position_controller",
    "attitude_controller",
    "rate_controller",
)

BlockFactory = Callable[[object, System], System]


def _port_names(system: System, kind: str) -> set[str]:
    if kind == "input":
        return {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
    return {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}


def make_block(
    name: str, scenario: object, stock: System, blocks: Mapping[str, BlockFactory] | None
) -> System:
    """The system to add as block `name`: `stock`, or what `blocks[name]` makes of it.

    Parameters
    ----------
    name : str
        The block's name in the diagram (one of `BLOCK_NAMES`).
    scenario : Scenario
        The scenario the loop is built for (passed to the factory).
    stock : System
        The stock block for this scenario.
    blocks : mapping of str to callable, optional
        Replacement factories by block name.

    Returns
    -------
    System
        The block to add; a replacement has at least the stock block's port names, with
        the same sizes (ConfigError naming the block and the port otherwise).
    """
    if not blocks or name not in blocks:
        return stock
    try:
        system = blocks[name](scenario, stock)
    except Exception as e:  # the user's factory: its failure is one line naming the block
        raise ConfigError(f"blocks.{name}: the factory raised {type(e).__name__}: {e}") from e
    if not isinstance(system, System):
        raise ConfigError(f"blocks.{name}: the factory returned {type(system).__name__}, not a Drake System")
    for kind in ("input", "output"):
        missing = _port_names(stock, kind) - _port_names(system, kind)
        if missing:
            raise ConfigError(
                f"blocks.{name}: no {kind} port {sorted(missing)[0]!r} (the stock block has it)"
            )
        get = system.GetInputPort if kind == "input" else system.GetOutputPort
        get_stock = stock.GetInputPort if kind == "input" else stock.GetOutputPort
        for port in _port_names(stock, kind):
            if get(port).size() != get_stock(port).size():
                raise ConfigError(
                    f"blocks.{name}: {kind} port {port!r} has size {get(port).size()}, "
                    f"the stock block's has {get_stock(port).size()}"
                )
    return system


# The blocks each feedback mode builds (the rest of BLOCK_NAMES is absent in that mode).
BLOCKS_IN_MODE = {
    "truth": ("position_controller", "attitude_controller", "rate_controller"),
    "vision": (
        "camera",
        "vision_estimator",
        "smoothing_filter",
        "position_controller",
        "attitude_controller",
        "rate_controller",
    ),
    "vision_ekf": BLOCK_NAMES,
}


def check_block_names(blocks: Mapping[str, BlockFactory] | None, feedback: str) -> None:
    """ConfigError for a block name the loop does not have, one this feedback mode does not
    build (a replacement that would be silently ignored), or a factory that is not callable."""
    for name, factory in (blocks or {}).items():
        if name not in BLOCK_NAMES:
            raise ConfigError(f"blocks: no block named {name!r}; the blocks are {', '.join(BLOCK_NAMES)}")
        if name not in BLOCKS_IN_MODE[feedback]:
            raise ConfigError(
                f"blocks.{name}: feedback: {feedback} has no {name}; its blocks are {', '.join(BLOCKS_IN_MODE[feedback])}"
            )
        if not callable(factory):
            raise ConfigError(f"blocks.{name}: {type(factory).__name__} is not a factory(scenario, stock)")
