"""Loop blocks: parsing, validation and the block-diagonal part they define."""

import numpy as np
import pytest

from design.mu.approximation import ApproximationError, diagonal_approximation
from design.mu.blocks import BlocksError, LoopBlocks
from design.mu.frequency import StateSpace
from design.mu.structure import Block


def test_a_cli_spec_gives_zero_based_groups_and_full_blocks():
    blocks = LoopBlocks.parse("1,3;2", 3)
    assert blocks.groups == ((0, 2), (1,))
    assert blocks.order == [0, 2, 1]
    assert blocks.structure().blocks == (Block(2, "full"), Block(1, "full"))


def test_the_singletons_are_the_diagonal_structure():
    assert LoopBlocks.singletons(3).structure().blocks == (Block(1),) * 3


@pytest.mark.parametrize("spec", ["1,2;2,3", "1;3", "1,x;2,3"])
def test_a_spec_that_is_not_a_partition_of_the_loops_is_rejected(spec):
    with pytest.raises(BlocksError, match="blocks"):
        LoopBlocks.parse(spec, 3)


def test_a_spec_for_another_number_of_loops_is_rejected():
    with pytest.raises(BlocksError, match="has 4 loops"):
        LoopBlocks.parse("1,2;3", 4)


def test_contiguous_reorders_rows_and_columns_together():
    M = np.arange(9.0).reshape(3, 3)
    out = LoopBlocks(((0, 2), (1,))).contiguous(M)
    assert out.tolist() == [[0, 2, 1], [6, 8, 7], [3, 5, 4]]


def test_a_block_diagonal_part_that_loses_an_unstable_pole_is_refused():
    # One RHP pole at +0.1 seen only through the coupling G_13 (input 3 -> output 1): the block
    # (1, 2) and the SISO loop 3 both miss it.
    A = np.diag([0.1, -1.0, -2.0, -3.0])
    B = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    C = np.array([[1.0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    with pytest.raises(ApproximationError, match="implemented for SISO loops only"):
        diagonal_approximation(StateSpace(A, B, C, np.zeros((3, 3))), blocks=LoopBlocks(((0, 1), (2,))))
