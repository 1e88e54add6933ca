// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: enum values by name, for the rules, integrators and layouts chosen by name.

#include <array>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>

namespace viscera::detail {

template <class E, std::size_t N>
using NameTable = std::array<std::pair<const char*, E>, N>;

// The value named `name`; std::invalid_argument listing the names otherwise. `what` names the kind.
template <class E, std::size_t N>
E from_name(std::string_view name, const NameTable<E, N>& table, const char* what) {
  for (const auto& [n, value] : table)
    if (name == n) return value;
  std::string expected;
  for (const auto& [n, value] : table) expected += (expected.empty() ? "" : ", ") + std::string(n);
  throw std::invalid_argument(std::string("unknown ") + what + " '" + std::string(name) + "' (expected one of " +
                              expected + ")");
}

template <class E, std::size_t N>
const char* name_of(E value, const NameTable<E, N>& table) {
  for (const auto& [n, v] : table)
    if (v == value) return n;
  return "?";
}

// std::invalid_argument unless value is in the table (an enum cast from a bad int). `what` names the kind.
template <class E, std::size_t N>
void check_named(E value, const NameTable<E, N>& table, const char* what) {
  for (const auto& [n, v] : table)
    if (v == value) return;
  throw std::invalid_argument(std::string(what) + " out of range: " + std::to_string(static_cast<long long>(value)));
}

}  // namespace viscera::detail
