"""The loop drawn as Graphviz DOT (`hsvs diagram`): one record per system (name | type),
each sub-diagram a cluster with its blocks inside, one edge per connection labelled
``output → input``, drawn between the leaf systems that really produce and consume it.

Unlike Drake's own GetGraphvizString it uses no HTML labels, so every Graphviz build
(including the WebAssembly one) draws it.
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, InputPortIndex, OutputPortIndex, System


def _escape(text: str) -> str:
    return "".join("\\" + c if c in '{}|<>"\\' else c for c in text)


def _key(system: System) -> str:
    """A system's key: its name (unique in the loop), as pydrake may hand the same C++
    system back as another Python object."""
    return system.get_name()


def _source(system: System, port: int) -> tuple[System, int]:
    """The leaf system and output port behind `system`'s output `port`."""
    while isinstance(system, Diagram):
        system, port = system.get_output_port_locator(OutputPortIndex(port))
        port = int(port)
    return system, port


def _sinks(system: System, port: int) -> list[tuple[System, int]]:
    """The leaf systems and input ports behind `system`'s input `port`."""
    if not isinstance(system, Diagram):
        return [(system, port)]
    return [
        leaf
        for inner, p in system.GetInputPortLocators(InputPortIndex(port))
        for leaf in _sinks(inner, int(p))
    ]


def _nodes(diagram: Diagram, ids: dict[str, str], lines: list[str]) -> None:
    for s in diagram.GetSystems():
        if isinstance(s, Diagram):
            lines.append(f"subgraph cluster_{len(ids)} {{")
            ids[_key(s)] = f"cluster_{len(ids)}"
            lines.append(
                f'label="{_escape(s.get_name())} ({_escape(type(s).__name__)})"; color=grey50; fontsize=12;'
            )
            _nodes(s, ids, lines)
            lines.append("}")
            continue
        ids[_key(s)] = f"s{len(ids)}"
        style = ", color=grey60, fontcolor=grey40" if s.get_name().startswith("log_") else ""
        label = f"{_escape(s.get_name())}|{_escape(type(s).__name__)}"
        lines.append(f'{ids[_key(s)]} [label="{label}"{style}];')


def _edges(diagram: Diagram, ids: dict[str, str], lines: list[str]) -> None:
    for (dst, dst_port), (src, src_port) in diagram.connection_map().items():
        leaf_src, out = _source(src, int(src_port))
        out_name = leaf_src.get_output_port(out).get_name()
        for leaf_dst, inp in _sinks(dst, int(dst_port)):
            in_name = leaf_dst.get_input_port(inp).get_name()
            label = _escape(f"{out_name} → {in_name}")
            lines.append(f'{ids[_key(leaf_src)]} -> {ids[_key(leaf_dst)]} [label="{label}"];')
    for s in diagram.GetSystems():
        if isinstance(s, Diagram):
            _edges(s, ids, lines)


def diagram_dot(diagram: Diagram) -> str:
    """The DOT source of `diagram`, sub-diagrams as clusters.

    Parameters
    ----------
    diagram : Diagram
        The Drake diagram to draw (every system, sub-diagrams walked).

    Returns
    -------
    str
        The DOT source, ending with a newline.
    """
    lines = [
        f'digraph "{_escape(diagram.get_name())}" {{',
        "rankdir=LR; compound=true; node [shape=record, fontsize=11, fontname=Helvetica]; "
        "edge [fontsize=8, fontname=Helvetica];",
    ]
    ids: dict[str, str] = {}
    _nodes(diagram, ids, lines)
    _edges(diagram, ids, lines)
    lines.append("}")
    return "\n".join(lines) + "\n"
