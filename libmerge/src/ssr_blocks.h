// Shared by the SSR units: the block structure of a module's stacked factors.
#pragma once

#include <pwmerge/bank.h>

#include <vector>

namespace pwmerge::detail {

// The rank of each expert that adapts `module`, in expert order: the blocks of A_c, B_c, G, Q.
std::vector<Eigen::Index> block_ranks(const BankModule& module);

}  // namespace pwmerge::detail
