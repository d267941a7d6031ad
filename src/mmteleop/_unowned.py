"""Arrays without a memory owner for the compiled kernels: stack work arrays, borrowed views.

``np.empty((6, 9))`` in a kernel that runs every millisecond costs a heap allocation and
its release each time, and numba counts references to the array atomically wherever it
is handed on. The slave's step made about sixty such temporaries a period (a Jacobian,
a bound, a mask); together with the counts they took more time than its arithmetic.

:func:`stack_array` gives the same array type (C order, aligned) in the stack frame of
the function that makes it: no allocation and no reference counts (the array has no
memory owner, as one from ``numba.carray``). The rules, which nothing checks:

- the shape is made of integer literals (``stack_array((6, 9), np.float64)``): the
  frame's size is fixed when the kernel compiles;
- the array lives as long as the call of the function that made it (of the caller, for
  a function compiled with ``inline="always"``): a kernel may hand it to the functions
  it calls, but never returns it nor stores it in anything that outlives the call;
- its contents start undefined: fill it before reading it (``a[:] = 0.0`` where the
  code had ``np.zeros``).

The same pattern as numba_celltree's stack-allocated arrays (Deltares).

:func:`borrowed` strips the owner from arrays the caller keeps alive: a kernel that
runs many ticks on a session's state (:func:`mmteleop.runtime.tick.run_ticks`) hands
the same few hundred arrays through its inlined parts every tick, and numba counts each
hand-over with an atomic increment and decrement. Borrowed, the counts find no owner and
cost a test and a return. The rule: the views die with the call (nothing returns or
stores them), and the caller holds the arrays until it returns.
"""

from __future__ import annotations

from typing import Any

from numba import types
from numba.core import cgutils, errors
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@intrinsic(prefer_literal=True)
def stack_array(typingctx: Any, shape: Any, dtype: Any) -> Any:
    """An uninitialised C-order array of literal ``shape`` and ``dtype`` on the stack."""
    tuple_type: Any = shape  # (BaseTuple's stubs lack .types)
    dims = tuple_type.types if isinstance(shape, types.BaseTuple) else (shape,)
    if not all(isinstance(d, types.IntegerLiteral) and d.literal_value > 0 for d in dims):
        raise errors.TypingError(f"stack_array: the shape must be positive integer literals, got {shape}")
    sizes = [int(d.literal_value) for d in dims]
    element = dtype.dtype
    array_type = types.Array(element, len(sizes), "C")

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        data_type = context.get_data_type(element)
        count = 1
        for s in sizes:
            count *= s
        # alloca_once puts the buffer in the entry block: once per call, also in a loop
        data = cgutils.alloca_once(builder, data_type, size=count)
        itemsize = context.get_abi_sizeof(data_type)
        strides = []
        step = itemsize
        for s in reversed(sizes):
            strides.append(step)
            step *= s
        intp = context.get_value_type(types.intp)
        ary = make_array(array_type)(context, builder)
        populate_array(
            ary,
            data=data,
            shape=[intp(s) for s in sizes],
            strides=[intp(s) for s in reversed(strides)],
            itemsize=intp(itemsize),
            meminfo=None,
        )
        return ary._getvalue()

    return array_type(shape, dtype), codegen


def _strip_owner(context: Any, builder: Any, ty: Any, value: Any) -> Any:
    """``value`` of type ``ty`` with every array in it (tuples searched) made unowned."""
    if isinstance(ty, types.Array):
        ary = make_array(ty)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        tuple_type: Any = ty  # (BaseTuple's stubs lack .types)
        for i, member in enumerate(tuple_type.types):
            part = _strip_owner(context, builder, member, builder.extract_value(value, i))
            value = builder.insert_value(value, part, i)
        return value
    context.nrt.incref(builder, ty, value)  # anything else: a new reference, as returned
    return value


@intrinsic
def borrowed(typingctx: Any, x: Any) -> Any:
    """``x`` (an array, or a tuple holding arrays, nested) with views that own nothing."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return _strip_owner(context, builder, signature.args[0], args[0])

    return x(x), codegen
