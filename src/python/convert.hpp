// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Checked conversions of Python objects to Eigen arrays, shared by the binding files: index arrays must
// be integers within int32 and of the right shape (never truncated or wrapped), coordinates real
// numbers. Errors are std::invalid_argument (ValueError in Python).

#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

namespace viscera::python {

namespace nb = nanobind;
using namespace nb::literals;

// typed arrays that the Python layer made contiguous and checked (ids: never negative, never wrapped)
using Points = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Ids = nb::ndarray<const std::uint64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using IdRows = nb::ndarray<const std::uint64_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// (not cached in a static: its destructor would run after the interpreter is gone)
inline nb::module_ numpy() { return nb::module_::import_("numpy"); }

inline std::string text_of(nb::handle h) { return nb::repr(h).c_str(); }
inline std::string dtype_of(const nb::object& array) { return nb::cast<std::string>(array.attr("dtype").attr("name")); }

// numpy.asarray(obj) with its shape checked: `columns` > 0 for a #N by columns array, 0 for a vector;
// an empty input of any shape is an empty array
inline nb::object as_array(nb::handle obj, int columns, const std::string& what, const std::string& kind) {
  nb::object array;
  try {
    array = numpy().attr("asarray")(obj);
  } catch (const nb::python_error& e) {
    if (!e.matches(PyExc_ValueError) && !e.matches(PyExc_TypeError)) throw;  // KeyboardInterrupt, MemoryError, ...
    throw std::invalid_argument(what + " must be " + kind + ": " + e.what());
  }
  if (nb::cast<long long>(array.attr("size")) == 0) return array;
  const auto ndim = nb::cast<int>(array.attr("ndim"));
  const nb::tuple shape = array.attr("shape");
  if (columns == 0 && ndim != 1)
    throw std::invalid_argument(what + " must be a vector of " + kind + ", got shape " + text_of(shape));
  if (columns > 0 && (ndim != 2 || nb::cast<long long>(shape[1]) != columns))
    throw std::invalid_argument(what + " must be a #N by " + std::to_string(columns) + " array of " + kind +
                                ", got shape " + text_of(shape) + ": it needs " + std::to_string(columns) + " columns");
  return array;
}

// a checked index array: integers (never floats, booleans or strings) within int32, never wrapped
template <int Columns>
auto to_indices(nb::handle obj, const std::string& what) {
  using Out = Eigen::Matrix<int, Eigen::Dynamic, Columns == 0 ? 1 : Columns, Columns == 0 ? Eigen::ColMajor : Eigen::RowMajor>;
  const nb::object array = as_array(obj, Columns, what, "integers (vertex indices)");
  const auto size = nb::cast<long long>(array.attr("size"));
  const int columns = Columns == 0 ? 1 : Columns;
  if (size == 0) return Out(0, columns);
  const std::string dkind = nb::cast<std::string>(array.attr("dtype").attr("kind"));
  if (dkind != "i" && dkind != "u")
    throw std::invalid_argument(what + " must be integers (vertex indices), got " +
                                dtype_of(array) + " values");
  // the range as Python integers (exact for int64 and uint64)
  const nb::int_ lo = nb::int_(array.attr("min")()), hi = nb::int_(array.attr("max")());
  for (const nb::int_& v : {lo, hi}) {
    long long x = 0;
    if (!nb::try_cast(v, x) || x < std::numeric_limits<int>::min() || x > std::numeric_limits<int>::max())
      throw std::invalid_argument(what + " holds " + text_of(v) + ": out of range of int32 vertex indices");
  }
  const auto flat = nb::cast<nb::ndarray<const int, nb::c_contig, nb::device::cpu>>(
      numpy().attr("ascontiguousarray")(array, "dtype"_a = "int32").attr("reshape")(-1));
  Out out(static_cast<Eigen::Index>(size / columns), columns);
  std::memcpy(out.data(), flat.data(), static_cast<std::size_t>(size) * sizeof(int));
  return out;
}

// a checked array of real numbers (integers convert; booleans, complex numbers, strings do not)
template <int Columns>
Eigen::Matrix<double, Eigen::Dynamic, Columns, Eigen::RowMajor> to_reals(nb::handle obj, const std::string& what) {
  using Out = Eigen::Matrix<double, Eigen::Dynamic, Columns, Eigen::RowMajor>;
  const nb::object array = as_array(obj, Columns, what, "real numbers");
  const auto size = nb::cast<long long>(array.attr("size"));
  if (size == 0) return Out(0, Columns);
  const std::string dkind = nb::cast<std::string>(array.attr("dtype").attr("kind"));
  if (dkind != "f" && dkind != "i" && dkind != "u")
    throw std::invalid_argument(what + " must be real numbers, got " +
                                dtype_of(array) + " values");
  const auto flat = nb::cast<nb::ndarray<const double, nb::c_contig, nb::device::cpu>>(
      numpy().attr("ascontiguousarray")(array, "dtype"_a = "float64").attr("reshape")(-1));
  Out out(static_cast<Eigen::Index>(size / Columns), Columns);
  std::memcpy(out.data(), flat.data(), static_cast<std::size_t>(size) * sizeof(double));
  return out;
}

// a fixed-size vector from any sequence of real numbers (a list, a tuple, a numpy array)
template <int N>
Eigen::Matrix<double, N, 1> vector_of(nb::handle obj, const char* what) {
  nb::object array;
  try {
    array = numpy().attr("asarray")(obj, "dtype"_a = "float64");
  } catch (const nb::python_error& e) {
    if (!e.matches(PyExc_ValueError) && !e.matches(PyExc_TypeError)) throw;
    throw std::invalid_argument(std::string(what) + " must be " + std::to_string(N) + " real numbers");
  }
  if (nb::cast<int>(array.attr("ndim")) != 1 || nb::cast<long long>(array.attr("size")) != N)
    throw std::invalid_argument(std::string(what) + " must be " + std::to_string(N) + " real numbers, got shape " +
                                text_of(array.attr("shape")));
  Eigen::Matrix<double, N, 1> out;
  for (int k = 0; k < N; ++k) out(k) = nb::cast<double>(array[nb::int_(k)]);
  return out;
}

// a numpy array taking over a vector
template <class T>
inline nb::object adopt(std::vector<T>&& values, std::initializer_list<std::size_t> shape) {
  auto* heap = new std::vector<T>(std::move(values));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::cast(nb::ndarray<nb::numpy, T>(heap->data(), shape, owner));
}
// (1-D)
template <class T>
inline nb::object adopt(std::vector<T>&& values) {
  const std::size_t n = values.size();
  return adopt(std::move(values), {n});
}

}  // namespace viscera::python
