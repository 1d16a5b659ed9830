"""The Taichi memory an object owns: the SNode trees its fields were placed in.

Taichi places every ``ti.field(..., shape=...)`` in an implicit root builder and turns the
builder into an SNode tree the next time a kernel runs or a field is read. A tree lives until
``ti.reset()``, whether or not anything still refers to its fields, and the LLVM backends have
512 tree slots (``kMaxNumSnodeTreesLlvm``, taichi/inc/constants.h): without destruction the
process segfaults at the 513th. ``SNodeTree.destroy()`` frees a tree's memory and pushes its id
onto ``Program::free_snode_tree_ids_``, from which ``Program::allocate_snode_tree_id`` takes the
next id (taichi/program/program.cpp, v1.7.4), so destroyed slots are reused.

The physics modules create their fields with plain ``ti.field``; rather than route every call
through an explicit ``ti.FieldsBuilder``, :func:`recording` notes the trees Taichi finalises while
an object is built, and :func:`destroy` frees exactly those.
"""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def recording(trees: list):
    """Append to ``trees`` every SNode tree finalised inside the block.

    Fields placed before the block are finalised first (they belong to someone else), and the
    block's own last fields are finalised at its end, so that they do not share a tree with
    fields created later by others.
    """
    from taichi._snode.fields_builder import FieldsBuilder
    from taichi.lang import impl

    destroy(_collected)
    impl.get_runtime().materialize()
    original = FieldsBuilder._finalize

    def finalize(builder, *args, **kwargs):
        tree = original(builder, *args, **kwargs)
        trees.append(tree)
        return tree

    FieldsBuilder._finalize = finalize
    try:
        yield trees
    finally:
        try:
            impl.get_runtime().materialize()
        finally:
            FieldsBuilder._finalize = original


def destroy(trees: list) -> None:
    """Free the trees (idempotent). Taichi then recompiles kernels at their next launch, since
    its compiled kernels may refer to the freed nodes."""
    from taichi.lang import impl

    if impl.get_runtime().prog is not None:  # after ti.reset() the trees went with the program
        for tree in trees:
            if not tree.destroyed:
                tree.destroy()
    trees.clear()


#: Trees of objects the garbage collector freed, destroyed when the next object is built.
_collected: list = []


def destroy_later(trees: list, _pending: list = _collected) -> None:
    """For ``__del__``: the collector may run inside any Taichi call (a kernel being compiled),
    where destroying a tree, which invalidates every compiled kernel, is not safe. (The list is
    bound at definition: at interpreter exit the module's globals are gone before the objects.)"""
    _pending.extend(trees)
    trees.clear()


def clear_fields(obj) -> None:
    """Zero every Taichi field that is an attribute of obj (as a new field starts)."""
    from taichi.lang.field import Field

    for value in vars(obj).values():
        if isinstance(value, Field):
            value.fill(0)


def tree_count() -> int:
    """Tree slots in use or freed for reuse by this Taichi program (its high-water mark)."""
    from taichi.lang import impl

    return impl.get_runtime().prog.get_snode_tree_size()
