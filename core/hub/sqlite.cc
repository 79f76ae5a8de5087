#include "core/hub/sqlite.h"

#include <sqlite3.h>

namespace piazza::hub {
namespace {

[[noreturn]] void Fail(sqlite3* db, std::string_view what) {
  throw StoreError(std::string(what) + ": " + (db ? sqlite3_errmsg(db) : "out of memory"),
                   db ? (sqlite3_extended_errcode(db) & 0xff) : SQLITE_NOMEM);
}

}  // namespace

SqliteDatabase::SqliteDatabase(const std::filesystem::path& path) : path_(path) {
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX;
  if (sqlite3_open_v2(path.c_str(), &db_, flags, nullptr) != SQLITE_OK) {
    const std::string message = db_ ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    db_ = nullptr;
    throw StoreError(path.string() + ": cannot open database: " + message);
  }
  sqlite3_busy_timeout(db_, 5000);
  Execute("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;");
}

SqliteDatabase::~SqliteDatabase() {
  for (auto& [sql, cached] : cache_) sqlite3_finalize(cached.statement);
  sqlite3_close(db_);
}

bool StoreError::disk_full() const { return sqlite_code_ == SQLITE_FULL; }

void SqliteDatabase::Execute(std::string_view sql) {
  char* error = nullptr;
  const std::string text(sql);
  const int code = sqlite3_exec(db_, text.c_str(), nullptr, nullptr, &error);
  if (code != SQLITE_OK) {
    const std::string message = error ? error : "unknown error";
    sqlite3_free(error);
    throw StoreError(path_.string() + ": " + message, code & 0xff);
  }
}

SqliteStatement SqliteDatabase::Prepare(std::string_view sql) {
  std::unique_lock lock(cache_mutex_);
  auto [it, inserted] = cache_.try_emplace(std::string(sql));
  CachedStatement& cached = it->second;
  ++num_compiled_;
  if (cached.in_use) {  // Nested use of the same text: one of its own.
    lock.unlock();
    return {db_, sql};
  }
  if (!inserted) {
    --num_compiled_;
  } else if (sqlite3_prepare_v2(db_, sql.data(), static_cast<int>(sql.size()), &cached.statement,
                                nullptr) != SQLITE_OK) {
    cache_.erase(it);
    Fail(db_, "prepare");
  }
  cached.in_use = true;
  return {this, &cached};
}

size_t SqliteDatabase::num_compiled() const {
  std::lock_guard lock(cache_mutex_);
  return num_compiled_;
}

void SqliteDatabase::Return(CachedStatement* cached) {
  // Reset first: a statement stepped part way holds a read transaction open until then.
  sqlite3_reset(cached->statement);
  sqlite3_clear_bindings(cached->statement);
  std::lock_guard lock(cache_mutex_);
  cached->in_use = false;
}

int64_t SqliteDatabase::LastInsertRowId() const { return sqlite3_last_insert_rowid(db_); }

int SqliteDatabase::Changes() const { return sqlite3_changes(db_); }

SqliteStatement::SqliteStatement(sqlite3* db, std::string_view sql) : db_(db) {
  if (sqlite3_prepare_v2(db, sql.data(), static_cast<int>(sql.size()), &statement_, nullptr) !=
      SQLITE_OK) {
    Fail(db, "prepare");
  }
}

SqliteStatement::SqliteStatement(SqliteDatabase* owner, SqliteDatabase::CachedStatement* cached)
    : db_(owner->db_), statement_(cached->statement), owner_(owner), cached_(cached) {}

SqliteStatement::~SqliteStatement() {
  if (cached_) {
    owner_->Return(cached_);
  } else {
    sqlite3_finalize(statement_);
  }
}

SqliteStatement::SqliteStatement(SqliteStatement&& other) noexcept
    : db_(other.db_), statement_(other.statement_), owner_(other.owner_), cached_(other.cached_) {
  other.statement_ = nullptr;
  other.owner_ = nullptr;
  other.cached_ = nullptr;
}

SqliteStatement& SqliteStatement::Bind(int index, int64_t value) {
  if (sqlite3_bind_int64(statement_, index, value) != SQLITE_OK) Fail(db_, "bind");
  return *this;
}

SqliteStatement& SqliteStatement::Bind(int index, double value) {
  if (sqlite3_bind_double(statement_, index, value) != SQLITE_OK) Fail(db_, "bind");
  return *this;
}

SqliteStatement& SqliteStatement::Bind(int index, std::string_view value) {
  if (sqlite3_bind_text(statement_, index, value.data(), static_cast<int>(value.size()),
                        SQLITE_TRANSIENT) != SQLITE_OK) {
    Fail(db_, "bind");
  }
  return *this;
}

SqliteStatement& SqliteStatement::Bind(int index, std::optional<double> value) {
  return value ? Bind(index, *value) : BindNull(index);
}

SqliteStatement& SqliteStatement::BindNull(int index) {
  if (sqlite3_bind_null(statement_, index) != SQLITE_OK) Fail(db_, "bind");
  return *this;
}

void SqliteStatement::Reset() { sqlite3_reset(statement_); }

bool SqliteStatement::Step() {
  const int result = sqlite3_step(statement_);
  if (result == SQLITE_ROW) return true;
  if (result == SQLITE_DONE) return false;
  Fail(db_, "step");
}

int64_t SqliteStatement::Int(int column) const { return sqlite3_column_int64(statement_, column); }

double SqliteStatement::Real(int column) const { return sqlite3_column_double(statement_, column); }

std::string SqliteStatement::Text(int column) const {
  const auto* text = sqlite3_column_text(statement_, column);
  const int size = sqlite3_column_bytes(statement_, column);
  return text ? std::string(reinterpret_cast<const char*>(text), static_cast<size_t>(size))
              : std::string();
}

bool SqliteStatement::IsNull(int column) const {
  return sqlite3_column_type(statement_, column) == SQLITE_NULL;
}

std::optional<double> SqliteStatement::OptionalReal(int column) const {
  if (IsNull(column)) return std::nullopt;
  return Real(column);
}

SqliteTransaction::SqliteTransaction(SqliteDatabase& db) : db_(db) {
  db_.Execute("BEGIN IMMEDIATE");
}

SqliteTransaction::~SqliteTransaction() {
  if (!done_) {
    try {
      db_.Execute("ROLLBACK");
    } catch (const StoreError&) {  // Nothing more to do: the transaction is gone either way.
    }
  }
}

void SqliteTransaction::Commit() {
  db_.Execute("COMMIT");
  done_ = true;
}

}  // namespace piazza::hub
