// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// A hash map from persistent ids (64-bit, never ~0) to small values: open addressing with linear
// probing in one flat array, deletion by backward shift (no tombstones), at most half full. For the
// id -> slot and id -> handle maps that every local mesh change updates a few dozen times: a
// std::unordered_map allocates a node per insertion and chases a pointer per lookup.
//
// The subset of std::unordered_map's interface the engine uses (find / end / count / at /
// operator[] / erase / size / reserve / clear / iteration over (id, value) pairs, in no particular
// order). Any insertion or erasure invalidates iterators.
//
// (The tables hold the whole mesh's ids, megabytes: a change's new ids would each cost a cache miss
// if hashed apart.)

#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <type_traits>
#include <utility>
#include <vector>

namespace viscera {

template <class V>
class IdMap {
 public:
  using key_type = std::uint64_t;
  using mapped_type = V;
  using value_type = std::pair<std::uint64_t, V>;
  static constexpr std::uint64_t kEmpty = ~std::uint64_t{0};  // the key of an empty slot (no id is ~0)

  template <bool Const>
  class Iterator {
   public:
    using Slot = std::conditional_t<Const, const value_type, value_type>;
    Iterator() = default;
    Iterator(Slot* at, Slot* end) : at_(at), end_(end) { skip(); }
    Slot& operator*() const { return *at_; }
    Slot* operator->() const { return at_; }
    Iterator& operator++() {
      ++at_;
      skip();
      return *this;
    }
    bool operator==(const Iterator& o) const { return at_ == o.at_; }
    operator Iterator<true>() const { return {at_, end_}; }

   private:
    friend class IdMap;
    void skip() {
      while (at_ != end_ && at_->first == kEmpty) ++at_;
    }
    Slot* at_ = nullptr;
    Slot* end_ = nullptr;
  };
  using iterator = Iterator<false>;
  using const_iterator = Iterator<true>;

  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  iterator begin() { return {slots_.data(), slots_.data() + slots_.size()}; }
  iterator end() { return {slots_.data() + slots_.size(), slots_.data() + slots_.size()}; }
  const_iterator begin() const { return {slots_.data(), slots_.data() + slots_.size()}; }
  const_iterator end() const { return {slots_.data() + slots_.size(), slots_.data() + slots_.size()}; }

  void clear() {
    slots_.clear();
    size_ = 0;
    shift_ = 64;
  }
  // whether n entries fit without rehashing
  bool has_room(std::size_t n) const { return 2 * n <= slots_.size(); }
  // room for n entries without rehashing
  void reserve(std::size_t n) {
    if (2 * n > slots_.size()) rehash(std::bit_ceil(std::max<std::size_t>(2 * n, 16)));
  }

  iterator find(std::uint64_t key) {
    const std::size_t i = locate(key);
    return i == kNone ? end() : iterator(slots_.data() + i, slots_.data() + slots_.size());
  }
  const_iterator find(std::uint64_t key) const {
    const std::size_t i = locate(key);
    return i == kNone ? end() : const_iterator(slots_.data() + i, slots_.data() + slots_.size());
  }
  std::size_t count(std::uint64_t key) const { return locate(key) == kNone ? 0 : 1; }
  V& at(std::uint64_t key) {
    const std::size_t i = locate(key);
    if (i == kNone) throw std::out_of_range("IdMap::at: no such id");
    return slots_[i].second;
  }
  const V& at(std::uint64_t key) const {
    const std::size_t i = locate(key);
    if (i == kNone) throw std::out_of_range("IdMap::at: no such id");
    return slots_[i].second;
  }
  // the value of key, default-constructed if it was not there
  V& operator[](std::uint64_t key) {
    if (key == kEmpty) throw std::invalid_argument("IdMap: the id ~0 is reserved");
    if (2 * (size_ + 1) > slots_.size()) rehash(slots_.empty() ? 16 : 2 * slots_.size());
    const std::size_t mask = slots_.size() - 1;
    for (std::size_t i = home(key);; i = (i + 1) & mask) {
      if (slots_[i].first == key) return slots_[i].second;
      if (slots_[i].first == kEmpty) {
        slots_[i].first = key;
        slots_[i].second = V{};
        ++size_;
        return slots_[i].second;
      }
    }
  }
  // removes key; the number removed (0 or 1)
  std::size_t erase(std::uint64_t key) {
    const std::size_t i = locate(key);
    if (i == kNone) return 0;
    erase_slot(i);
    return 1;
  }
  void erase(const_iterator it) { erase_slot(static_cast<std::size_t>(it.at_ - slots_.data())); }

 private:
  static constexpr std::size_t kNone = ~std::size_t{0};
  // ids come from counters: runs of 4 consecutive ids get 4 consecutive slots (the tets of one change
  // share cache lines), the runs spread by Fibonacci hashing
  std::size_t home(std::uint64_t key) const {
    const auto run = static_cast<std::size_t>(((key >> 2) * 0x9E3779B97F4A7C15ull) >> shift_);
    return (run & ~std::size_t{3}) | static_cast<std::size_t>(key & 3);
  }
  std::size_t locate(std::uint64_t key) const {
    if (slots_.empty() || key == kEmpty) return kNone;
    const std::size_t mask = slots_.size() - 1;
    for (std::size_t i = home(key);; i = (i + 1) & mask) {
      if (slots_[i].first == key) return i;
      if (slots_[i].first == kEmpty) return kNone;
    }
  }
  // backward-shift deletion: the entries after the hole that may move into it do
  void erase_slot(std::size_t i) {
    const std::size_t mask = slots_.size() - 1;
    for (std::size_t j = (i + 1) & mask; slots_[j].first != kEmpty; j = (j + 1) & mask) {
      const std::size_t h = home(slots_[j].first);
      // the entry at j stays unless its home lies cyclically outside (i, j]
      if (((j - h) & mask) >= ((j - i) & mask)) {
        slots_[i] = std::move(slots_[j]);
        i = j;
      }
    }
    slots_[i].first = kEmpty;
    slots_[i].second = V{};
    --size_;
  }
  void rehash(std::size_t capacity) {  // capacity: a power of two
    std::vector<value_type> old(capacity, value_type{kEmpty, V{}});  // (if this throws, nothing changed)
    old.swap(slots_);
    shift_ = 64 - std::countr_zero(capacity);
    size_ = 0;
    for (value_type& e : old)
      if (e.first != kEmpty) (*this)[e.first] = std::move(e.second);
  }
  std::vector<value_type> slots_;
  std::size_t size_ = 0;
  int shift_ = 64;
};

}  // namespace viscera
