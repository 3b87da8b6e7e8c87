"""A graph pass that splits small state vectors into their components inside compiled roll-outs.

A dynamics module written in the common style, ``x.unbind(-1)`` … ``torch.stack(…, -1)``, makes
every step materialise an (…, n) state whose n coordinates interleave in memory; inductor's CPU
code then cannot vectorise over the batch. In the post-grad graph the pattern is a ``select``
(or ``unbind``) of a ``cat`` of ``unsqueeze``d pieces, often through ``where``, ``expand`` and
elementwise arithmetic. This pass reads each selected component straight from the pieces, pushing
the selection through those ops, so the stacked state is no longer needed where only its
components are used: each coordinate stays a contiguous vector over the batch. It changes no
value (each rewrite is an identity on tensors) and leaves every other graph alone.
"""

from __future__ import annotations

import operator

import torch
from torch._inductor.custom_graph_pass import CustomGraphPass, get_hash_for_files
from torch.fx import Graph, Node

aten = torch.ops.aten

#: Elementwise ops the selection is pushed through (their broadcasting is handled per argument).
ELEMENTWISE = frozenset(
    {
        aten.add.Tensor,
        aten.sub.Tensor,
        aten.mul.Tensor,
        aten.div.Tensor,
        aten.neg.default,
        aten.sin.default,
        aten.cos.default,
        aten.tanh.default,
        aten.exp.default,
        aten.pow.Tensor_Scalar,
        aten.mul.Scalar,
        aten.add.Scalar,
        aten.where.self,
    }
)


def _shape(value) -> tuple[int, ...]:
    return tuple(value.meta["val"].shape) if isinstance(value, Node) else ()


def _pieces(node: Node, dim: int) -> list[Node] | None:
    """The a_i of node = cat([unsqueeze(a_i, dim), …], dim) (a stack along the negative ``dim``), else None."""
    if not (isinstance(node, Node) and node.op == "call_function" and node.target is aten.cat.default):
        return None
    rank = len(_shape(node))
    if (node.args[1] if len(node.args) > 1 else 0) % rank != dim % rank:
        return None
    pieces = []
    for p in node.args[0]:
        if not (isinstance(p, Node) and p.target is aten.unsqueeze.default and p.args[1] % rank == dim % rank):
            return None
        pieces.append(p.args[0])
    return pieces


class _Components:
    """Component i along a negative dim of graph values, built on demand and memoised."""

    def __init__(self, graph: Graph):
        self.graph, self.memo = graph, {}

    def reaches_stack(self, node, dim: int) -> bool:
        """Whether selecting along ``dim`` from ``node`` can be pushed back to a stack's pieces."""
        if not (isinstance(node, Node) and node.op == "call_function"):
            return False
        if node.target is aten.cat.default:
            return _pieces(node, dim) is not None
        if node.target is aten.expand.default:
            src = node.args[0]
            same = len(_shape(src)) == len(_shape(node)) and _shape(src)[dim] == _shape(node)[dim]
            return same and self.reaches_stack(src, dim)
        if node.target in ELEMENTWISE and not node.kwargs:
            return any(self._carries(a, node, dim) and self.reaches_stack(a, dim) for a in node.args)
        return False

    @staticmethod
    def _carries(arg, node: Node, dim: int) -> bool:
        """Whether ``arg`` of ``node`` has ``dim`` at its full size (not broadcast along it)."""
        shape = _shape(arg)
        return isinstance(arg, Node) and len(shape) >= -dim and shape[dim] == _shape(node)[dim]

    def _emit(self, target, args, before: Node) -> Node:
        with self.graph.inserting_before(before):
            node = self.graph.call_function(target, tuple(args))
        node.meta["val"] = target(*(a.meta["val"] if isinstance(a, Node) else a for a in args))
        return node

    def get(self, node: Node, dim: int, i: int, before: Node) -> Node:
        key = (node, dim, i)
        if key not in self.memo:
            self.memo[key] = self._build(node, dim, i, before)
        return self.memo[key]

    def _build(self, node: Node, dim: int, i: int, before: Node) -> Node:
        pieces = _pieces(node, dim)
        if pieces is not None:
            return pieces[i]
        if node.op == "call_function" and node.target is aten.expand.default and self.reaches_stack(node, dim):
            sizes = list(node.args[1])
            del sizes[len(sizes) + dim]
            return self._emit(aten.expand.default, (self.get(node.args[0], dim, i, before), sizes), before)
        if node.op == "call_function" and node.target in ELEMENTWISE and self.reaches_stack(node, dim):
            args = []
            for a in node.args:
                if self._carries(a, node, dim):
                    args.append(self.get(a, dim, i, before))
                elif isinstance(a, Node) and len(_shape(a)) >= -dim:  # broadcast along dim (size 1)
                    args.append(self._emit(aten.select.int, (a, dim, 0), before))
                else:
                    args.append(a)
            return self._emit(node.target, args, before)
        return self._emit(aten.select.int, (node, dim, i), before)


def split_stacked_states(graph: Graph) -> int:
    """Rewrite every select/unbind that reaches a stack to read the component directly; returns
    how many were rewritten. Dead stacks are removed."""
    parts, count = _Components(graph), 0
    for node in list(graph.nodes):
        if node.op != "call_function":
            continue
        if node.target is aten.select.int:
            src, dim, index = node.args
        elif node.target is operator.getitem and getattr(node.args[0], "target", None) is aten.unbind.int:
            unbind = node.args[0]
            src, dim, index = unbind.args[0], (unbind.args[1] if len(unbind.args) > 1 else 0), node.args[1]
        else:
            continue
        rank = len(_shape(src))
        neg = dim % rank - rank
        if parts.reaches_stack(src, neg):
            node.replace_all_uses_with(parts.get(src, neg, index % _shape(src)[neg], node))
            count += 1
    graph.eliminate_dead_code()
    return count


class SplitStackedStates(CustomGraphPass):
    """:func:`split_stacked_states` as an inductor post-grad pass (``post_grad_custom_pre_pass``)."""

    def __call__(self, graph: Graph) -> None:
        split_stacked_states(graph)

    def uuid(self):
        return get_hash_for_files((__file__,))
