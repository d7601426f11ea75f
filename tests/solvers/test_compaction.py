"""solvers/compaction.py: Members bookkeeping and select_blocks against dense block_diag indexing.

The first test was moved here from tests/solvers/test_batch_stopping.py (it is about this module alone)."""

import warnings

import torch

from robrel_torch.solvers.compaction import Members, select_blocks


def test_members_and_select_blocks_against_dense_indexing():
    g = torch.Generator().manual_seed(0)
    B, r, k = 5, 3, 4
    blocks = [torch.where(torch.rand(r, k, generator=g) < 0.5, torch.randn(r, k, generator=g), 0.0) for _ in range(B)]
    dense = torch.block_diag(*blocks)
    csr = dense.to_sparse_csr()
    idx = torch.tensor([4, 1, 1, 3])
    got = select_blocks(csr, idx, r, k).to_dense()
    assert torch.equal(got, torch.block_diag(*[blocks[i] for i in idx.tolist()]))
    m = Members(B, "cpu")
    local = m.keep(torch.tensor([True, False, True, True, False]))
    assert local.tolist() == [0, 2, 3] and m.active.tolist() == [0, 2, 3]
    assert m.positions(torch.tensor([False, True, True])).tolist() == [2, 3]
    full = m.scatter(torch.zeros(B), torch.tensor([1.0, 2.0, 3.0]))
    assert full.tolist() == [1.0, 0.0, 2.0, 3.0, 0.0]


def test_select_blocks_keeps_int32_indices_and_handles_empty_rows_and_selections():
    g = torch.Generator().manual_seed(3)
    B, r, k = 4, 2, 3
    blocks = [torch.randn(r, k, generator=g, dtype=torch.float64) for _ in range(B)]
    blocks[2][1] = 0.0  # an empty row
    dense = torch.block_diag(*blocks)
    csr = dense.to_sparse_csr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        csr32 = torch.sparse_csr_tensor(csr.crow_indices().int(), csr.col_indices().int(), csr.values(), csr.shape)
    idx = torch.tensor([2, 0])
    got = select_blocks(csr32, idx, r, k)
    assert got.crow_indices().dtype == torch.int32 and got.col_indices().dtype == torch.int32
    assert torch.equal(got.to_dense(), torch.block_diag(blocks[2], blocks[0]))
    # a selection's product equals the dense one's (how the solvers use it)
    v = torch.randn(2 * k, generator=g, dtype=torch.float64)
    assert torch.allclose(got @ v, torch.block_diag(blocks[2], blocks[0]) @ v, atol=1e-14)
    none = select_blocks(csr, torch.zeros(0, dtype=torch.int64), r, k)
    assert none.shape == (0, 0) and none.values().numel() == 0


def test_members_keep_twice_tracks_full_batch_positions():
    m = Members(6, "cpu")
    m.keep(torch.tensor([False, True, True, True, False, True]))  # 1, 2, 3, 5
    local = m.keep(torch.tensor([True, False, True, True]))        # 1, 3, 5
    assert local.dtype == torch.int64 and local.tolist() == [0, 2, 3]
    assert m.n == 3 and m.active.tolist() == [1, 3, 5]
    full = m.scatter(torch.zeros(2, 6), torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), dim=1)
    assert full.tolist() == [[0, 1, 0, 2, 0, 3], [0, 4, 0, 5, 0, 6]]
