// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Growable flat storage shared with the views handed out to bindings.
//
// The model and the state keep every per-vertex and per-spring array in a Buffer. A Buffer owns
// its memory through a shared pointer so that a view (a numpy array, say) can keep the memory it
// reads alive: when the mesh changes and a Buffer is resized while views of it exist, the Buffer
// moves to fresh storage and the old memory stays valid (unchanged) until the last view drops it.
// The hot path only ever sees raw pointers taken once per step.

#include <algorithm>
#include <cstddef>
#include <memory>
#include <vector>

namespace viscera {

template <class T>
class Buffer {
 public:
  Buffer() : data_(std::make_shared<std::vector<T>>()) {}
  explicit Buffer(std::size_t n, T value = T{}) : data_(std::make_shared<std::vector<T>>(n, value)) {}
  // New storage holding values: a topology change builds its arrays so, and moves them in, so that
  // views of the old ones keep the old memory, unchanged, and never alias the new.
  explicit Buffer(std::vector<T> values) : data_(std::make_shared<std::vector<T>>(std::move(values))) {}

  // copies are deep: two models never share per-element storage.
  Buffer(const Buffer& other) : data_(std::make_shared<std::vector<T>>(*other.data_)) {}
  Buffer& operator=(const Buffer& other) {
    if (this != &other) data_ = std::make_shared<std::vector<T>>(*other.data_);
    return *this;
  }
  // a moved-from Buffer is empty (no storage: size 0), and usable (a moved-from State is refused
  // as sized for another topology, and reset() sizes it anew; it dereferenced null)
  Buffer(Buffer&&) noexcept = default;
  Buffer& operator=(Buffer&&) noexcept = default;

  std::size_t size() const { return data_ ? data_->size() : 0; }
  T* data() { return data_ ? data_->data() : nullptr; }
  const T* data() const { return data_ ? data_->data() : nullptr; }
  T& operator[](std::size_t i) { return (*data_)[i]; }
  const T& operator[](std::size_t i) const { return (*data_)[i]; }
  T* begin() { return data(); }
  T* end() { return data() + size(); }
  const T* begin() const { return data(); }
  const T* end() const { return data() + size(); }

  // Replaces the contents: in place when the size is unchanged (views see the new values);
  // otherwise views taken before keep the old memory, unchanged and valid.
  void assign(std::vector<T> values) {
    if (!data_)
      data_ = std::make_shared<std::vector<T>>(std::move(values));
    else if (values.size() == data_->size())
      std::copy(values.begin(), values.end(), data_->begin());
    else if (data_.use_count() > 1)
      data_ = std::make_shared<std::vector<T>>(std::move(values));
    else
      *data_ = std::move(values);
  }

  // The storage, for a change in place (a local mesh change grows, shrinks and edits arrays so).
  // Views taken before keep the old memory, unchanged: if any exists the values move to new storage
  // first (a copy, with the room the old storage had: what reserve() made stays made), so that a view
  // never sees memory that is being resized or rewritten.
  std::vector<T>& edit() {
    if (!data_) data_ = std::make_shared<std::vector<T>>();
    if (data_.use_count() > 1) {
      auto copy = std::make_shared<std::vector<T>>();
      copy->reserve(data_->capacity());
      copy->assign(data_->begin(), data_->end());
      data_ = std::move(copy);
    }
    return *data_;
  }

  // How many values the storage holds room for.
  std::size_t capacity() const { return data_ ? data_->capacity() : 0; }
  // Room for n values, where no view holds the storage (then nothing anyone holds moves); one that a
  // view holds is left as it is.
  void reserve_unviewed(std::size_t n) {
    if (!data_) data_ = std::make_shared<std::vector<T>>();
    if (data_.use_count() == 1) data_->reserve(n);
  }

  // Sets every entry to value, in place (views see the change).
  void fill(T value) {
    if (data_) std::fill(data_->begin(), data_->end(), value);
  }

  // Handle that keeps the current storage alive (for views held by bindings).
  std::shared_ptr<const void> keep_alive() const { return data_; }

 private:
  std::shared_ptr<std::vector<T>> data_;
};

}  // namespace viscera
